use clap::Parser;
use invs_runtime::commands::Cli;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    invs_runtime::commands::init_tracing(cli.verbose);
    match invs_runtime::commands::dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
