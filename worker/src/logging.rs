//! The worker's tracing set-up, as the learner's (`server::logging`): `RUST_LOG` filters (default
//! `info`), events on standard error, readable text or one JSON object per line.
//! `worker::run` never installs a subscriber itself; the binary calls [`init`].

use std::io::IsTerminal as _;

use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;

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
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    let ansi = std::io::stderr().is_terminal() && !no_color;
    install(format, std::io::stderr, ansi);
}

/// Installs the global subscriber, writing to `writer` without colour (tests capture the lines
/// this way). A second call is ignored.
pub fn init_with_writer<W>(format: LogFormat, writer: W)
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
{
    install(format, writer, false);
}

fn install<W>(format: LogFormat, writer: W, ansi: bool)
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
{
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(ansi);
    let _ = match format {
        LogFormat::Text => builder.with_target(false).try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
}
