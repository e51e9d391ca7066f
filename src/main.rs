//! The `servoscope` command line: parse, install the one Ctrl-C handler, set up the
//! diagnostics, dispatch (one module per subcommand in `cli/`), map errors to exit codes
//! (0 success, 1 runtime failure, 2 bad input, 130 interrupted).

mod cli;

use clap::Parser;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

fn main() -> ExitCode {
    // First Ctrl-C: stop at the next step and keep what was recorded (exit 130); second:
    // exit at once.
    if let Err(e) = ctrlc::set_handler(|| {
        if cli::STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    }) {
        eprintln!("warning: Ctrl-C will not stop runs cleanly: {e}");
    }
    let args = cli::Args::parse();
    // Rerun's warnings (a failing sink, a disabled stream) reach the terminal.
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .without_time()
        .try_init();
    match cli::run(&args) {
        Ok(code) => code,
        // A failure caused by Ctrl-C (an external controller interrupted before `ready`) is
        // an interruption, not the user's mistake.
        Err(f) if servoscope::interrupt::requested() => {
            eprintln!("interrupted: {:#}", f.error);
            ExitCode::from(130)
        }
        Err(f) => {
            eprintln!("error: {:#}", f.error);
            ExitCode::from(f.code)
        }
    }
}
