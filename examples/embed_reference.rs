//! One location through the Rust API, its arrays written raw: what the Python module's
//! tests (python/tests/) compare their outputs with byte for byte, and the Rust side of
//! the Python module's per-call overhead (tools/python-overhead.py, docs/embedding.md).
//!
//!     embed_reference --mesh LQ --trajectory T --rig R --weights W --out DIR [--line N] [--runs K]
//!
//! Renders the rig's views at trajectory pose N (0: the first) and corrects them:
//! DIR/features.f32 (V×8×H×W), DIR/ids.u32 (V×H×W), DIR/idepth.f32 (holes filled, the
//! default) and DIR/idepth-nofill.f32 (holes kept at 0), native-endian. With `--runs K`,
//! then times K renders and K corrections of that location and prints each call's
//! median in ms (`render_ms 12.3`, `correct_ms 45.6`).

use clap::Parser;
use mvrefine::files::write_atomically;
use mvrefine::geometry::camera::mat4_to_rows;
use mvrefine::geometry::trajectory::Trajectory;
use mvrefine::{Engine, Mesh, Refiner, Renderer, Rig};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    mesh: PathBuf,
    #[arg(long)]
    trajectory: PathBuf,
    #[arg(long)]
    rig: PathBuf,
    #[arg(long)]
    weights: PathBuf,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    line: usize,
    #[arg(long)]
    runs: Option<usize>,
}

fn bytes<T: bytemuck::Pod>(values: &[T]) -> &[u8] {
    bytemuck::cast_slice(values)
}

/// The median of `runs` timings of `call`, in ms.
fn median_ms(runs: usize, mut call: impl FnMut() -> mvrefine::Result<()>) -> mvrefine::Result<f64> {
    let mut ms = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        call()?;
        ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    Ok(ms[ms.len() / 2])
}

fn run(a: &Args) -> mvrefine::Result<()> {
    let poses = Trajectory::load(&a.trajectory, None)?.poses;
    let pose = poses.get(a.line).ok_or_else(|| mvrefine::Error::file(&a.trajectory, format!("--line {}: the trajectory has {} poses", a.line, poses.len())))?;
    let cameras = Rig::load(&a.rig)?.cameras(&mat4_to_rows(pose));
    let engine = Engine::new()?;
    let renderer = Renderer::new(&engine, &Mesh::load(&a.mesh)?)?;
    let refiner = Refiner::load(&engine, &a.weights)?;
    let views = renderer.render(&cameras)?;
    let filled: Vec<f32> = refiner.correct(&views)?.into_iter().flat_map(|i| i.data).collect();
    refiner.set_fill_holes(false);
    let kept: Vec<f32> = refiner.correct(&views)?.into_iter().flat_map(|i| i.data).collect();
    refiner.set_fill_holes(true);
    mvrefine::files::create_dir_all(&a.out)?;
    write_atomically(&a.out.join("features.f32"), bytes(&views.features))?;
    write_atomically(&a.out.join("ids.u32"), bytes(&views.ids))?;
    write_atomically(&a.out.join("idepth.f32"), bytes(&filled))?;
    write_atomically(&a.out.join("idepth-nofill.f32"), bytes(&kept))?;
    if let Some(runs) = a.runs {
        println!("render_ms {:.3}", median_ms(runs, || renderer.render(&cameras).map(drop))?);
        println!("correct_ms {:.3}", median_ms(runs, || refiner.correct(&views).map(drop))?);
    }
    for m in engine.take_validation_messages() {
        eprintln!("embed_reference: vulkan: {m}");
    }
    Ok(())
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(&args) {
        eprintln!("embed_reference: {e}");
        std::process::exit(1);
    }
}
