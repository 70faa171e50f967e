//! The instruction sets the PDE steps' hot loops are compiled for, chosen at run time.
//!
//! The crate is built for baseline x86-64 (SSE2: two f64 lanes), so the same binary and the
//! same Docker image run on any x86-64 machine. The loops of the PDE steps are branch-free
//! slice loops that LLVM vectorises; compiled again for AVX2 (four lanes, one-instruction
//! blends) or AVX-512 (eight lanes, mask registers) they run up to twice as fast, and the
//! second-order ARZ step (two MUSCL reconstructions of many simple operations each) gains
//! most (docs/benchmarks.md, "The ARZ step"). Each hot entry point is therefore compiled three
//! times, by `multiversion!`, and dispatched per call on the widest instruction set that
//! the CPU has and that [`current`] allows.
//!
//! **Results do not depend on the instruction set, bit for bit.** Every operation in these
//! loops (add, subtract, multiply, divide, square root, compare, select, bit operations) is
//! exactly rounded by IEEE 754 whatever the vector width; no loop reduces across cells, so no
//! sum is reassociated; and FMA is not enabled (nor would rustc contract `a * b + c` into
//! one: it emits no contraction flags). Tested for both models by stepping the same states
//! under every instruction set this CPU has and comparing every bit (`sim/tests/simd.rs`).
//!
//! Which set runs: the widest one available, unless the environment variable
//! `WAVEBREAK_SIMD` (`auto`, `avx512`, `avx2` or `baseline`) caps it for the process, or
//! [`with_isa`] for a closure on the current thread (the benchmarks time all three in one
//! binary). The binaries check the variable at start-up ([`check_env`]) and refuse a bad
//! value; inside the library a value that cannot be used falls back to `auto`.
//!
//! Safety: the only `unsafe` of this crate is the call of a `#[target_feature]` function in the
//! dispatcher that `multiversion!` writes, and each such call sits behind a run-time check
//! (`is_x86_feature_detected!`, through [`Isa::is_available`]) of exactly the features that
//! function is compiled with, made on every call, so no value of [`Isa`] from anywhere can run
//! an instruction the CPU lacks.

use std::cell::Cell;
use std::fmt;
use std::sync::OnceLock;

/// An instruction set the hot loops are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// Baseline x86-64 (SSE2), or the target's own baseline on other architectures.
    Baseline,
    /// x86-64 with AVX2 (four f64 lanes).
    Avx2,
    /// x86-64 with AVX2 and AVX-512 F/DQ/VL (eight f64 lanes, mask registers).
    Avx512,
}

/// The name of the environment variable that caps the instruction set (module docs).
pub const ENV_VAR: &str = "WAVEBREAK_SIMD";

impl Isa {
    /// Every instruction set, narrowest first.
    pub const ALL: [Isa; 3] = [Isa::Baseline, Isa::Avx2, Isa::Avx512];

    /// The name used by `WAVEBREAK_SIMD` and in the benchmarks' tables.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Whether this CPU runs it (detected at run time; cached by the standard library).
    #[inline]
    pub fn is_available(self) -> bool {
        match self {
            Isa::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest instruction set this CPU runs.
    pub fn best_available() -> Isa {
        Isa::ALL
            .into_iter()
            .rev()
            .find(|i| i.is_available())
            .unwrap_or(Isa::Baseline)
    }

    /// Every instruction set this CPU runs, narrowest first.
    pub fn available() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|i| i.is_available()).collect()
    }
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A value of `WAVEBREAK_SIMD`, or a request for [`with_isa`], that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimdError {
    /// Not one of the names.
    #[error(
        "{ENV_VAR}={value:?}: expected one of auto, avx512, avx2, baseline (the widest \
         instruction set the PDE loops may use)"
    )]
    Unknown {
        /// The value given.
        value: String,
    },
    /// A set this CPU does not have.
    #[error("{what}: this CPU does not have {isa} (it has: {have})")]
    Unavailable {
        /// Where the request came from (`WAVEBREAK_SIMD=avx512`, `with_isa`).
        what: String,
        /// The set asked for.
        isa: Isa,
        /// What the CPU has, comma-separated.
        have: String,
    },
}

fn have() -> String {
    Isa::available()
        .iter()
        .map(|i| i.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Parses a value of `WAVEBREAK_SIMD`: `None` (unset, empty or `auto`) is the widest available.
pub fn parse_env_value(value: Option<&str>) -> Result<Isa, SimdError> {
    let v = value.map(str::trim).unwrap_or("");
    let isa = match v.to_ascii_lowercase().as_str() {
        "" | "auto" => return Ok(Isa::best_available()),
        "avx512" => Isa::Avx512,
        "avx2" => Isa::Avx2,
        "baseline" | "sse2" => Isa::Baseline,
        _ => {
            return Err(SimdError::Unknown {
                value: v.to_string(),
            });
        }
    };
    if !isa.is_available() {
        return Err(SimdError::Unavailable {
            what: format!("{ENV_VAR}={v}"),
            isa,
            have: have(),
        });
    }
    Ok(isa)
}

/// Checks `WAVEBREAK_SIMD` and returns the instruction set the process will use; the binaries
/// call it at start-up so that a bad value is refused with its name and value.
pub fn check_env() -> Result<Isa, SimdError> {
    parse_env_value(std::env::var(ENV_VAR).ok().as_deref())
}

fn process_default() -> Isa {
    static DEFAULT: OnceLock<Isa> = OnceLock::new();
    *DEFAULT.get_or_init(|| check_env().unwrap_or_else(|_| Isa::best_available()))
}

thread_local! {
    static OVERRIDE: Cell<Option<Isa>> = const { Cell::new(None) };
}

/// The instruction set the hot loops run with on this thread now: [`with_isa`]'s, else the
/// process's (`WAVEBREAK_SIMD`, else the widest available).
#[inline]
pub fn current() -> Isa {
    OVERRIDE.with(|o| o.get()).unwrap_or_else(process_default)
}

/// Runs `f` with the hot loops of this thread compiled for `isa` (for tests and benchmarks;
/// nested calls restore the outer choice). Refused when this CPU does not have `isa`.
pub fn with_isa<R>(isa: Isa, f: impl FnOnce() -> R) -> Result<R, SimdError> {
    if !isa.is_available() {
        return Err(SimdError::Unavailable {
            what: "with_isa".to_string(),
            isa,
            have: have(),
        });
    }
    struct Restore(Option<Isa>);
    impl Drop for Restore {
        fn drop(&mut self) {
            OVERRIDE.with(|o| o.set(self.0));
        }
    }
    let _restore = Restore(OVERRIDE.with(|o| o.replace(Some(isa))));
    Ok(f())
}

/// Defines a function that runs an `#[inline(always)]` generic body compiled for the
/// instruction set [`current`] chooses (module docs):
///
/// ```ignore
/// multiversion! {
///     /// Docs.
///     pub fn step(p: &Params, rho: &mut [f64]) -> f64 => step_body;
/// }
/// ```
///
/// `step_body` must have the same arguments, be `#[inline(always)]`, and so must every hot
/// function it calls (a function that is not inlined is compiled once, for the baseline).
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:path;) => {
        $(#[$m])*
        #[allow(unsafe_code)]
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,avx512f,avx512dq,avx512vl")]
                #[allow(clippy::too_many_arguments)]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                match $crate::simd::current() {
                    $crate::simd::Isa::Avx512 if $crate::simd::Isa::Avx512.is_available() => {
                        // SAFETY: `avx512` is compiled with avx2, avx512f, avx512dq and
                        // avx512vl, and `Isa::Avx512.is_available()` has just detected all four
                        // on this CPU.
                        return unsafe { avx512($($arg),*) };
                    }
                    $crate::simd::Isa::Avx512 | $crate::simd::Isa::Avx2
                        if $crate::simd::Isa::Avx2.is_available() =>
                    {
                        // SAFETY: `avx2` is compiled with avx2 alone, and
                        // `Isa::Avx2.is_available()` has just detected it on this CPU.
                        return unsafe { avx2($($arg),*) };
                    }
                    _ => {}
                }
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use multiversion;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_values_are_parsed_and_bad_ones_named() {
        assert_eq!(parse_env_value(None), Ok(Isa::best_available()));
        assert_eq!(parse_env_value(Some(" AUTO ")), Ok(Isa::best_available()));
        assert_eq!(parse_env_value(Some("baseline")), Ok(Isa::Baseline));
        let e = parse_env_value(Some("avx1024")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("WAVEBREAK_SIMD=\"avx1024\""), "{msg}");
        assert!(msg.contains("auto, avx512, avx2, baseline"), "{msg}");
        for isa in Isa::ALL {
            match parse_env_value(Some(isa.name())) {
                Ok(i) => assert!(i == isa && isa.is_available()),
                Err(e) => {
                    assert!(!isa.is_available());
                    let msg = e.to_string();
                    assert!(
                        msg.contains(isa.name()) && msg.contains("baseline"),
                        "{msg}"
                    );
                }
            }
        }
    }

    #[test]
    fn with_isa_sets_and_restores_the_thread_choice() {
        let outer = current();
        assert_eq!(with_isa(Isa::Baseline, current), Ok(Isa::Baseline));
        let nested = with_isa(Isa::Baseline, || {
            with_isa(Isa::best_available(), current).map(|inner| (inner, current()))
        });
        assert_eq!(nested, Ok(Ok((Isa::best_available(), Isa::Baseline))));
        assert_eq!(current(), outer);
        for isa in Isa::ALL {
            assert_eq!(with_isa(isa, || ()).is_ok(), isa.is_available());
        }
    }
}
