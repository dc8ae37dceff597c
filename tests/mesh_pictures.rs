//! The pictures `refine` and `compare-meshes` write of their meshes (issue 36.4), on a
//! short synthetic street (validation layer on, as tools/test runs it): they exist, have
//! the size of the rig's views stacked and enlarged, show a surface (not one colour),
//! and the distance colours stay on the colour map, clamped at τ.

use mvrefine::data::preview::turbo;
use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::eval::mesh_pictures::{picture_size, BACKGROUND, COLOUR_BAR_ROWS, DISTANCE_AMBIENT, MARGIN, PICTURES};
use mvrefine::render::Mesh;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-pictures-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mvrefine(args: &[&str]) -> String {
    let o: Output = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine");
    let text = format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{text}");
    assert!(!text.contains("vulkan:"), "validation messages: {text}");
    text
}

/// A PNG's width, height and RGB8 pixels.
fn read_png(path: &Path) -> (usize, usize, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    let pixels = buf[..info.buffer_size()].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    (info.width as usize, info.height as usize, pixels)
}

/// Whether `c` is Turbo at some t in [0, 1] under a light in [DISTANCE_AMBIENT, 1]
/// (each channel rounded once).
fn on_the_colour_map(c: [u8; 3]) -> bool {
    (0..=1000).map(|k| turbo(k as f64 / 1000.0)).any(|t| {
        let light = f64::from(c[0].max(c[1]).max(c[2])) / f64::from(t[0].max(t[1]).max(t[2])).max(1.0);
        (DISTANCE_AMBIENT - 0.02..=1.0 + 0.02).contains(&light) && (0..3).all(|i| (f64::from(c[i]) - f64::from(t[i]) * light).abs() <= 2.5)
    })
}

#[test]
fn refine_and_compare_meshes_picture_their_meshes() {
    let d = dir("street");
    let scene = synth::write(&SynthConfig { length: 8.0, seed: 6, ..SynthConfig::default() }, &d.join("scene")).unwrap();
    let (lq, hq, trajectory) = (scene.lq.to_str().unwrap(), scene.hq.to_str().unwrap(), scene.trajectory.to_str().unwrap());
    let refined = d.join("refined");
    let stdout = mvrefine(&["refine", "--mesh", lq, "--trajectory", trajectory, "--locations", "3", "--voxel", "0.1", "--out", refined.to_str().unwrap()]);
    // The built-in 48×144 rig has 4 views, stacked in each picture.
    let (width, height) = picture_size(&[(144, 48); 4], false);
    for k in 0..PICTURES {
        let path = refined.join(format!("mesh-view-{k}.png"));
        assert!(stdout.contains(&format!("wrote {}", path.display())), "the output names {}:\n{stdout}", path.display());
        let (w, h, pixels) = read_png(&path);
        assert_eq!((w, h), (width, height), "{}", path.display());
        let surface = pixels.iter().filter(|&&c| c != BACKGROUND && c != [255; 3]).count();
        let distinct: std::collections::HashSet<[u8; 3]> = pixels.iter().copied().collect();
        assert!(surface > w * h / 10 && distinct.len() > 20, "{}: {surface} surface pixels, {} colours", path.display(), distinct.len());
    }
    assert!(!refined.join(format!("mesh-view-{PICTURES}.png")).exists());

    // compare-meshes: the refined mesh against the high-quality one, pictured from the
    // same trajectory, and against a square 1 km away, so that every distance is above τ.
    let mesh = refined.join("mesh.ply");
    let far = d.join("far.ply");
    Mesh { positions: vec![[0.0, 1000.0, 0.0], [1.0, 1000.0, 0.0], [0.0, 1001.0, 0.0]], colors: vec![[0.5; 3]; 3], triangles: vec![[0, 1, 2]] }.write_ply(&far).unwrap();
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let (width, height) = picture_size(&[(144, 48); 4], true);
    let bar = (width - 2 * MARGIN) * COLOUR_BAR_ROWS;
    let top = turbo(1.0);
    for (reference, name) in [(hq, "hq"), (far.to_str().unwrap(), "far")] {
        let out = d.join(name);
        let stdout = mvrefine(&[
            "compare-meshes", "--reference", reference, "--mesh", mesh.to_str().unwrap(), "--samples", "20000", "--pictures-from", trajectory, "--rig", rig, "--tau", "0.05", "--out", out.to_str().unwrap(),
        ]);
        assert!(stdout.contains("mesh_distance-view-0.png") && stdout.contains(&format!("mesh_distance-view-{}.png", PICTURES - 1)), "{stdout}");
        let mut below_top = 0;
        for k in 0..PICTURES {
            let path = out.join(format!("mesh_distance-view-{k}.png"));
            let (w, h, pixels) = read_png(&path);
            assert_eq!((w, h), (width, height), "{}", path.display());
            // What is neither the views' background nor the white page: the surface and
            // the colour bar on the map, the text's grey and black.
            let painted: Vec<[u8; 3]> = pixels.iter().copied().filter(|&c| c != BACKGROUND && c != [255; 3]).collect();
            // (The mesh of 3 locations covers the first metres of the street the
            // pictures look along: less than refine's own pictures of it.)
            assert!(painted.len() > w * h / 50, "{}: {} surface pixels", path.display(), painted.len());
            let grey = |c: &[u8; 3]| c[0].abs_diff(c[1]) <= 2 && c[1].abs_diff(c[2]) <= 2;
            let off: Vec<&[u8; 3]> = painted.iter().filter(|&&c| !on_the_colour_map(c) && !grey(&c)).collect();
            assert!(off.is_empty(), "{}: colours off the map: {:?}", path.display(), &off[..off.len().min(10)]);
            let is_top = |c: &[u8; 3]| (0..3).all(|i| (f64::from(c[i]) - f64::from(top[i]) * f64::from(c[0]) / f64::from(top[0])).abs() <= 2.5);
            below_top += painted.iter().filter(|&&c| !grey(&c) && !is_top(&c)).count().saturating_sub(bar);
        }
        match name {
            // Clamped: beyond τ everything is the top colour (the bar aside).
            "far" => assert_eq!(below_top, 0, "every distance is above τ"),
            _ => assert!(below_top > 0, "the refined mesh is within τ of the reference somewhere"),
        }
    }
    std::fs::remove_dir_all(&d).ok();
}
