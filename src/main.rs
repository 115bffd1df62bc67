//! The `servo` command line: a thin layer over the `servo` library. `main` parses the
//! arguments, [`cli::run`] carries out the command, and an error is printed once and mapped to
//! the exit status of the README's table ([`cli::CliError::exit_code`]).

mod cli;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    cli::ignore_file_size_signal();
    match cli::run(cli::Cli::parse()).and_then(|code| cli::stdout_written().map(|()| code)) {
        Ok(code) => code,
        Err(e) => {
            cli::report(&e);
            e.exit_code()
        }
    }
}
