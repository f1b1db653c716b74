//! `gmah-train`: trains and evaluates GMAH and its baselines (see `gmah_trainer::cli`).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    // These networks are small: one thread is faster than two (SPEC §4.5), and the machine is
    // shared. Respect an explicit setting.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    gmah_trainer::malloc_tuning::keep_freed_memory();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    match gmah_trainer::cli::run(gmah_trainer::cli::Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
