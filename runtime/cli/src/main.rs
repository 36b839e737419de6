//! `invs-runtime`: the command-line front end. Each command parses its arguments and calls the
//! library that does the work (invs-realtime for one run, invs-campaigns for soak / scale /
//! multihost, invs-experiment, invs-sim, …); no orchestration lives here. Not to be confused
//! with invs-realtime's `run` module (one run of the system), which the `run` command calls.

mod commands;

use clap::Parser;
use commands::Cli;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    commands::init_tracing(cli.verbose);
    match commands::dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes, joined by ": ", leaving out a cause whose text the message
/// before it already ends with (the library errors print their source themselves).
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if msg.is_empty() {
            msg = text;
        } else if !msg.ends_with(&text) {
            msg.push_str(": ");
            msg.push_str(&text);
        }
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::error_chain;
    use anyhow::Context;

    #[test]
    fn a_cause_already_printed_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        #[derive(Debug, thiserror::Error)]
        #[error("cannot open w.bin: {source}")]
        struct Open {
            source: std::io::Error,
        }
        let e: anyhow::Result<()> = Err(Open { source: io }).context("loading the detector");
        assert_eq!(
            error_chain(&e.unwrap_err()),
            "loading the detector: cannot open w.bin: no such file"
        );
        let plain: anyhow::Result<()> = Err(anyhow::anyhow!("inner")).context("outer");
        assert_eq!(error_chain(&plain.unwrap_err()), "outer: inner");
    }
}
