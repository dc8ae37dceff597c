//! PNG pictures of a mesh, rendered with the engine's own rasteriser from a few
//! locations of a trajectory, so that `refine`'s and `compare-meshes`' meshes can be
//! seen without a mesh viewer. A picture stacks the rig's views at one location,
//! enlarged, the surface shaded by its normal against a light above and left of the
//! camera; `compare-meshes`' are coloured by each vertex's distance to the reference
//! (Turbo from 0 to τ, clamped above, with the colour bar in metres under the views).

use crate::plot::canvas::Canvas;
use crate::data::preview::{turbo, write_png};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Rig, ViewSample};
use crate::model::geometry::Pose;
use crate::render::views::{pose_rows, render_cameras};
use crate::render::raster::{GpuMesh, FEATURES};
use crate::render::Mesh;
use crate::vk::Context;
use std::path::{Path, PathBuf};

/// Pictures a mesh gets: locations evenly spaced along the trajectory.
pub const PICTURES: usize = 3;
/// A view is enlarged to about this width, so the pixels and captions are readable.
const PANEL_WIDTH: u32 = 576;
/// Where no surface is.
pub const BACKGROUND: [u8; 3] = [235, 235, 235];
/// The shaded mesh's colour under full light.
const CLAY: [f64; 3] = [0.86, 0.83, 0.76];
/// Towards the light, camera frame (x right, y down, z forward): above, a little left,
/// behind the camera, so the ground and the walls facing the camera are lit.
const LIGHT: [f64; 3] = [-0.3, -0.6, -0.75];
/// Light a surface turned away from it still gets: the shaded mesh, the distances (so
/// their colours stay readable against the colour bar).
const SHADED_AMBIENT: f64 = 0.3;
pub const DISTANCE_AMBIENT: f64 = 0.55;
/// Around the picture, pixels.
pub const MARGIN: usize = 10;
const TITLE: usize = 26;
const LABEL: usize = 22;
const GAP: usize = 8;
/// Rows of the colour bar of a distance picture.
pub const COLOUR_BAR_ROWS: usize = 14;

/// How the surface is coloured.
pub enum Colouring<'a> {
    /// By its shape alone.
    Shaded,
    /// By each vertex's distance to the reference (metres, one per vertex of the mesh).
    Distance { vertex_distances: &'a [f64], tau: f64 },
}

/// One picture: a location's views.
pub struct Picture {
    pub location: usize,
    /// Each view's name, camera and world_from_camera.
    pub views: Vec<(String, Intrinsics, Pose)>,
}

/// The pictures of up to [`PICTURES`] locations of `samples` evenly spaced, first and
/// last included (their unperturbed views through `rig`).
pub fn pictures_along(samples: &[ViewSample], rig: &Rig) -> Vec<Picture> {
    let mut locations: Vec<usize> = samples.iter().filter(|s| s.perturbation == 0).map(|s| s.location).collect();
    locations.dedup();
    let n = locations.len();
    let picks: Vec<usize> = match n {
        0 => Vec::new(),
        _ if n <= PICTURES => (0..n).collect(),
        _ => (0..PICTURES).map(|k| k * (n - 1) / (PICTURES - 1)).collect(),
    };
    picks
        .into_iter()
        .map(|k| Picture {
            location: locations[k],
            views: samples.iter().filter(|s| s.location == locations[k] && s.perturbation == 0).map(|s| (rig.views[s.view].name.clone(), rig.views[s.view].intrinsics, pose_rows(&s.world_from_camera))).collect(),
        })
        .collect()
}

/// How many times a view of this width is enlarged ([`PANEL_WIDTH`]).
fn zoom_of(width: u32) -> u32 {
    (PANEL_WIDTH / width).max(1)
}

/// `k` enlarged: the same rays through pixel centres [`zoom_of`] times denser.
fn enlarged(k: Intrinsics) -> Intrinsics {
    let zoom = zoom_of(k.width);
    let z = f64::from(zoom);
    Intrinsics { fx: k.fx * z, fy: k.fy * z, cx: (k.cx + 0.5) * z - 0.5, cy: (k.cy + 0.5) * z - 0.5, width: k.width * zoom, height: k.height * zoom }
}

/// How much of the light a camera-frame normal gets, in [ambient, 1].
fn shade(normal: [f64; 3], ambient: f64) -> f64 {
    let norm = LIGHT.iter().map(|l| l * l).sum::<f64>().sqrt();
    let lit = (0..3).map(|i| normal[i] * LIGHT[i]).sum::<f64>() / norm;
    ambient + (1.0 - ambient) * lit.max(0.0)
}

/// The colour of a distance picture's pixel: Turbo at `t` (distance over τ, clamped to
/// [0, 1]) under the `light` of [`shade`]: every surface pixel is a Turbo colour
/// scaled by a factor in [`DISTANCE_AMBIENT`], 1.
pub fn distance_rgb(t: f64, light: f64) -> [u8; 3] {
    turbo(t.clamp(0.0, 1.0)).map(|c| (f64::from(c) * light).round() as u8)
}

/// A rendered picture: RGB8, row-major.
pub struct Rendered {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// Renders `mesh` for every picture; `title` names the mesh in each.
pub fn render_pictures(ctx: &Context, mesh: &Mesh, pictures: &[Picture], colouring: &Colouring, title: &str, clip: (f64, f64)) -> Result<Vec<Rendered>> {
    // The distance goes to the rasteriser as the red channel (t in [0, 1]), which it
    // interpolates: a convex mix of values in [0, 1] stays on the colour map.
    let colors: Vec<[f32; 3]> = match colouring {
        Colouring::Shaded => mesh.colors.clone(),
        Colouring::Distance { vertex_distances, tau } => {
            if vertex_distances.len() != mesh.positions.len() {
                return Err(Error::Internal(format!("pictures of {title}: {} distances for {} vertices", vertex_distances.len(), mesh.positions.len())));
            }
            vertex_distances.iter().map(|d| [(d / tau).clamp(0.0, 1.0) as f32, 0.0, 0.0]).collect()
        }
    };
    let gpu = GpuMesh::upload(ctx, &mesh.positions, &colors, &mesh.triangles)?;
    let mut rendered = Vec::new();
    for picture in pictures {
        let mut panels = Vec::new();
        for (name, k, pose) in &picture.views {
            let k = enlarged(*k);
            let (features, _) = render_cameras(ctx, &gpu, &[(k, *pose)], clip.0, clip.1)?;
            panels.push((name.as_str(), k.width as usize, k.height as usize, colour_panel(&features.download_f32()?, colouring)));
        }
        let caption = format!("{title}: location {} of the trajectory", picture.location);
        let (width, height, rgb) = compose(&caption, &panels, colouring);
        rendered.push(Rendered { width, height, rgb });
    }
    Ok(rendered)
}

/// [`render_pictures`], or none, with a warning, where the mesh does not fit the device
/// beside what it holds (a street of hundreds of millions of triangles at `--simplify
/// 0`): pictures are not worth failing the run that made the mesh.
pub fn render_if_it_fits(ctx: &Context, mesh: &Mesh, pictures: &[Picture], colouring: &Colouring, title: &str, clip: (f64, f64)) -> Result<Vec<Rendered>> {
    match render_pictures(ctx, mesh, pictures, colouring, title, clip) {
        Err(e @ Error::OutOfDeviceMemory { .. }) => {
            log::warn!("{title}: no pictures drawn: {e}");
            Ok(Vec::new())
        }
        other => other,
    }
}

/// Writes the pictures as `<stem>-view-K.png` into `dir`, each atomically; returns the
/// paths written.
pub fn write_rendered(rendered: &[Rendered], dir: &Path, stem: &str) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (number, picture) in rendered.iter().enumerate() {
        let path = dir.join(format!("{stem}-view-{number}.png"));
        write_png(&path, picture.width, picture.height, &picture.rgb)?;
        written.push(path);
    }
    Ok(written)
}

/// One rendered view's features (`[8, h, w]`) as RGB.
fn colour_panel(features: &[f32], colouring: &Colouring) -> Vec<[u8; 3]> {
    let hw = features.len() / FEATURES;
    let channel = |c: usize, i: usize| f64::from(features[c * hw + i]);
    (0..hw)
        .map(|i| {
            if features[i] <= 0.0 {
                return BACKGROUND;
            }
            let normal = [channel(4, i), channel(5, i), channel(6, i)];
            match colouring {
                Colouring::Shaded => {
                    let light = shade(normal, SHADED_AMBIENT);
                    CLAY.map(|c| (255.0 * c * light).round() as u8)
                }
                Colouring::Distance { .. } => distance_rgb(channel(1, i), shade(normal, DISTANCE_AMBIENT)),
            }
        })
        .collect()
}

/// The picture: the title, each view under its name, and for distances the colour bar.
fn compose(title: &str, panels: &[(&str, usize, usize, Vec<[u8; 3]>)], colouring: &Colouring) -> (usize, usize, Vec<u8>) {
    let (width, height) = layout(&panels.iter().map(|p| (p.1, p.2)).collect::<Vec<_>>(), matches!(colouring, Colouring::Distance { .. }));
    let inner = width - 2 * MARGIN;
    let mut rgb = vec![255u8; width * height * 3];
    let mut put = |x: usize, y: usize, c: [u8; 3]| rgb[3 * (y * width + x)..3 * (y * width + x) + 3].copy_from_slice(&c);
    let mut labels = Vec::new();
    let mut y = MARGIN + TITLE;
    for (name, w, h, pixels) in panels {
        labels.push((name.to_string(), y));
        y += LABEL;
        for (i, &c) in pixels.iter().enumerate() {
            put(MARGIN + i % w, y + i / w, c);
        }
        y += h + GAP;
    }
    if let Colouring::Distance { .. } = colouring {
        for x in 0..inner {
            let c = distance_rgb(x as f64 / (inner - 1).max(1) as f64, 1.0);
            (y..y + COLOUR_BAR_ROWS).for_each(|row| put(MARGIN + x, row, c));
        }
    }
    let mut canvas = Canvas::new(&mut rgb, (width as u32, height as u32));
    canvas.text(title, 17.0, (MARGIN as i32, (MARGIN + 2) as i32), (0, 0, 0));
    for (name, top) in labels {
        canvas.text(&name, 15.0, (MARGIN as i32, (top + 2) as i32), (60, 60, 60));
    }
    if let Colouring::Distance { tau, .. } = colouring {
        let below = (y + COLOUR_BAR_ROWS + 4) as i32;
        canvas.text("0 m", 15.0, (MARGIN as i32, below), (0, 0, 0));
        canvas.text(&format!("distance to the reference, colour bar 0 to τ = {tau} m (and above)"), 15.0, ((MARGIN + inner / 6) as i32, below), (0, 0, 0));
    }
    (width, height, rgb)
}

/// The width and height of a picture of panels of these sizes (enlarged).
fn layout(panels: &[(usize, usize)], distance: bool) -> (usize, usize) {
    let inner = panels.iter().map(|p| p.0).max().unwrap_or(PANEL_WIDTH as usize);
    let legend = if distance { COLOUR_BAR_ROWS + TITLE } else { 0 };
    (2 * MARGIN + inner, MARGIN + TITLE + panels.iter().map(|p| LABEL + p.1 + GAP).sum::<usize>() + legend + MARGIN)
}

/// The size of the picture of views of these widths and heights (before enlarging),
/// for callers and tests that check what was written.
pub fn picture_size(views: &[(u32, u32)], distance: bool) -> (usize, usize) {
    let enlarged: Vec<(usize, usize)> = views.iter().map(|&(w, h)| (w, h, zoom_of(w))).map(|(w, h, z)| ((w * z) as usize, (h * z) as usize)).collect();
    layout(&enlarged, distance)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_light_is_bounded_and_the_colour_bar_clamps() {
        assert_eq!(shade([0.0, 0.0, 1.0], 0.3), 0.3, "a surface facing away gets the ambient light");
        let towards = LIGHT.map(|l| l / LIGHT.iter().map(|v| v * v).sum::<f64>().sqrt());
        assert!((shade(towards, 0.3) - 1.0).abs() < 1e-12);
        assert_eq!(distance_rgb(7.0, 1.0), turbo(1.0), "above τ: the top colour");
        assert_eq!(distance_rgb(-1.0, 1.0), turbo(0.0));
        assert_eq!(picture_size(&[(144, 48), (144, 48)], true).0, 2 * MARGIN + 576);
    }
}
