//! Runs every registered kernel check and prints one row per (kernel, shape): the
//! device result against the f64 CPU reference. Exits non-zero if any check fails.

use clap::Parser;
use mvrefine::dev::harness::{format_row, header};
use mvrefine::dev::registry;
use mvrefine::vk::Context;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "kernel-test", about = "Numeric checks of every kernel against its f64 CPU reference")]
struct Args {
    /// Run only the checks whose kernel name contains this.
    #[arg(long)]
    filter: Option<String>,
    /// Run the golden cases in every case folder under DIR instead of the checks.
    #[arg(long, value_name = "DIR")]
    golden: Option<std::path::PathBuf>,
    /// List the registered checks and exit.
    #[arg(long)]
    list: bool,
    /// Test-only: perturb the device result of this check, to show that a wrong
    /// kernel makes kernel-test fail.
    #[arg(long, hide = true)]
    perturb: Option<String>,
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let args = Args::parse();
    if args.list {
        for c in registry::checks() {
            println!("{:<18} shapes {:?}", c.name, c.shapes);
        }
        return ExitCode::SUCCESS;
    }
    let started = Instant::now();
    let ctx = match Context::new() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    if let Some(dir) = &args.golden {
        return run_golden(&ctx, dir);
    }
    let stats = ctx.pipeline_stats();
    println!("device: {} ({}), validation {}", ctx.info().name, ctx.info().driver_info, if ctx.validation_enabled() { "on" } else { "off" });
    match &stats.cache_file {
        Some(f) => println!("pipeline cache: {} ({} bytes loaded)", f.display(), stats.loaded_bytes),
        None => println!("pipeline cache: off"),
    }
    println!("{}", header());
    let rows = registry::run(&ctx, args.filter.as_deref(), args.perturb.as_deref(), |row| println!("{}", format_row(row)));
    let failed = rows.iter().filter(|r| !r.passed()).count();
    let stats = ctx.pipeline_stats();
    println!(
        "{} passed, {} failed; {} pipelines created in {:.2} s; total {:.2} s",
        rows.len() - failed,
        failed,
        stats.created,
        stats.creation_seconds,
        started.elapsed().as_secs_f64()
    );
    if rows.is_empty() {
        eprintln!("error: no check matches --filter {:?}", args.filter.unwrap_or_default());
        return ExitCode::FAILURE;
    }
    if failed > 0 { ExitCode::FAILURE } else { ExitCode::SUCCESS }
}

fn run_golden(ctx: &Context, dir: &std::path::Path) -> ExitCode {
    let cases = match registry::run_golden_dir(ctx, dir) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    println!("golden cases in {} (an element passes when |got - want| <= abs + rel * |want|)", dir.display());
    let mut failed = 0;
    for case in &cases {
        match case {
            Ok(report) => {
                failed += usize::from(!report.passed);
                println!("{:<32} {:<16} {}", report.name, report.op, if report.passed { "pass" } else { "FAIL" });
                for (name, index, got, want, ok) in &report.arrays {
                    println!("    {name:<10} worst element {index:>7}: got {got:>14.7e} want {want:>14.7e} {}", if *ok { "" } else { "FAIL" });
                }
            }
            Err(e) => {
                failed += 1;
                eprintln!("FAIL {e}");
            }
        }
    }
    println!("{} passed, {} failed", cases.len() - failed, failed);
    if failed > 0 { ExitCode::FAILURE } else { ExitCode::SUCCESS }
}
