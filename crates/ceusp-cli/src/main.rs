//! `ceusp`: the command-line tool of ceusp-edge.
//!
//! One subcommand per stage of the pipeline; each lives in its own module under
//! `crates/ceusp-cli/src/cli/` and owns its arguments, so new stages slot in as new variants of
//! [`cli::Command`].

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut src = std::error::Error::source(e.as_ref());
            while let Some(s) = src {
                eprintln!("  caused by: {s}");
                src = s.source();
            }
            std::process::ExitCode::FAILURE
        }
    }
}
