//! The `diverwatch` binary: parse, run, print the error, exit with a code.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = diverwatch::Cli::parse();
    match diverwatch::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
