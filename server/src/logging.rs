//! tracing set-up for the `learner` subcommands.

use tracing_subscriber::EnvFilter;

/// Log format on standard error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One readable line per event.
    #[default]
    Text,
    /// One JSON object per line.
    Json,
}

/// Installs a subscriber for the tools: `RUST_LOG` filters (default `info`), readable text on stderr.
pub fn init_cli() {
    init(LogFormat::Text);
}

/// Installs a global subscriber with the given format; `RUST_LOG` filters, default `info`.
/// Calling it twice is harmless (the second call is ignored).
pub fn init(format: LogFormat) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Text => builder.with_target(false).try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
}
