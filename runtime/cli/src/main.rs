//! `invs-runtime`: the command-line front end. Each command parses its arguments and calls the
//! library that does the work (invs-realtime, invs-experiment, invs-sim, …).

mod commands;

use clap::Parser;
use commands::Cli;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    commands::init_tracing(cli.verbose);
    match commands::dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
