//! tracing set-up for the `learner` subcommands.
//!
//! `learner train` reports every update as an `INFO` event of target [`PROGRESS_TARGET`] with
//! structured fields (version, env_steps, mean_return, approx_kl, ...) and a readable message.
//! In text mode that event is written as its message alone (the fields would repeat it); with
//! `--log-format json` it is one object with every field. `RUST_LOG` filters it by its target,
//! e.g. `RUST_LOG=info,wavebreak::progress=off` silences it.

use std::fmt;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::field::Visit;
use tracing_subscriber::fmt::format::{Format, Writer};
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// Log format on standard error (`--log-format`), the worker's.
pub use worker::logging::LogFormat;

/// Target of `learner train`'s per-update progress events.
pub const PROGRESS_TARGET: &str = "wavebreak::progress";

/// Installs a subscriber for the tools: `RUST_LOG` filters (default `info`), readable text on stderr.
pub fn init_cli() {
    init(LogFormat::Text);
}

/// Installs a global subscriber with the given format; `RUST_LOG` filters, default `info`.
/// Calling it twice is harmless (the second call is ignored). Text has colours only on a
/// terminal (and not with `NO_COLOR` set). The set-up is the worker's
/// ([`worker::logging::install`]) with this module's text format.
pub fn init(format: LogFormat) {
    worker::logging::install(
        format,
        std::io::stderr,
        worker::logging::stderr_ansi(),
        TextFormat,
    );
}

/// The text format: tracing-subscriber's default (without targets), except that progress events
/// ([`PROGRESS_TARGET`]) are written as `TIMESTAMP  LEVEL MESSAGE`, without their fields.
struct TextFormat;

impl<S, N> FormatEvent<S, N> for TextFormat
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let meta = event.metadata();
        if meta.target() != PROGRESS_TARGET {
            return Format::default()
                .with_target(false)
                .format_event(ctx, writer, event);
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        let ansi = writer.has_ansi_escapes();
        if ansi {
            write!(writer, "\x1b[2m")?;
        }
        SystemTime.format_time(&mut writer)?;
        let level = *meta.level();
        if ansi {
            let colour = match level {
                Level::TRACE => 35,
                Level::DEBUG => 34,
                Level::INFO => 32,
                Level::WARN => 33,
                Level::ERROR => 31,
            };
            write!(writer, "\x1b[0m \x1b[{colour}m{level:>5}\x1b[0m ")?;
        } else {
            write!(writer, " {level:>5} ")?;
        }
        writeln!(writer, "{}", message.0)
    }
}

/// Collects an event's `message` field.
struct Message(String);

impl Visit for Message {
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        }
    }

    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn fmt::Debug) {
        if field.name() == "message" {
            use fmt::Write as _;
            let _ = write!(self.0, "{value:?}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn text_writes_progress_events_as_their_message_and_others_as_usual() {
        let buf = Buf::default();
        let subscriber = tracing_subscriber::fmt()
            .with_writer({
                let buf = buf.clone();
                move || buf.clone()
            })
            .with_ansi(false)
            .event_format(TextFormat)
            .finish();
        tracing::subscriber::with_default(subscriber, || {
            tracing::info!(target: PROGRESS_TARGET, version = 3u64, approx_kl = 0.01, "update    3  kl 0.0100");
            tracing::info!(port = 80, "listening");
        });
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{text}");
        assert!(
            lines[0].ends_with("Z  INFO update    3  kl 0.0100"),
            "{text}"
        );
        assert!(!lines[0].contains("version="), "{text}");
        assert!(lines[1].ends_with("INFO listening port=80"), "{text}");
        assert!(!text.contains('\x1b'), "{text}");
    }
}
