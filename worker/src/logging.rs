//! The tracing set-up of both binaries, `worker` and `learner` (whose `learner_cli::logging`
//! re-exports [`LogFormat`] and installs its own text format through [`install`]): `RUST_LOG`
//! filters (default `info`), events on standard error, readable text or one JSON object per line.
//! `worker::run` never installs a subscriber itself; the binary calls [`init`].

use std::io::IsTerminal as _;

use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::{DefaultFields, Format, Full};
use tracing_subscriber::fmt::time::SystemTime;
use tracing_subscriber::fmt::{FormatEvent, MakeWriter};
use tracing_subscriber::registry::Registry;

/// Log format on standard error (`--log-format`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One readable line per event.
    #[default]
    Text,
    /// One JSON object per line (tracing-subscriber's JSON format: `timestamp`, `level`,
    /// `fields` with `message` and the event's fields, `target`).
    Json,
}

/// Installs the global subscriber, writing to standard error. Text is coloured only when
/// standard error is a terminal and `NO_COLOR` is unset, so piped logs hold no escape codes.
/// A second call is ignored.
pub fn init(format: LogFormat) {
    install(format, std::io::stderr, stderr_ansi(), text_format());
}

/// Installs the global subscriber, writing to `writer` without colour (tests capture the lines
/// this way). A second call is ignored.
pub fn init_with_writer<W>(format: LogFormat, writer: W)
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
{
    install(format, writer, false, text_format());
}

/// Whether text on standard error gets colours: standard error is a terminal and `NO_COLOR` is
/// unset or empty.
pub fn stderr_ansi() -> bool {
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    std::io::stderr().is_terminal() && !no_color
}

/// The worker's text format: tracing-subscriber's default, without targets.
fn text_format() -> Format<Full, SystemTime> {
    Format::default().with_target(false)
}

/// Installs the global subscriber: `RUST_LOG` filters (default `info`), events go to `writer`,
/// [`LogFormat::Text`] events are written by `text` (with ANSI escapes when `ansi`),
/// [`LogFormat::Json`] ones by tracing-subscriber's JSON format. A second call is ignored.
pub fn install<W, T>(format: LogFormat, writer: W, ansi: bool, text: T)
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
    T: FormatEvent<Registry, DefaultFields> + Send + Sync + 'static,
{
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(ansi);
    let _ = match format {
        LogFormat::Text => builder.event_format(text).try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
}
