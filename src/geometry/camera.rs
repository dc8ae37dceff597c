//! Pinhole intrinsics and rigid poses.
//!
//! Intrinsics follow DESIGN.md: pixel (row i, column j) has its centre at (u, v) = (j, i),
//! K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], OpenCV axes (x right, y down, z forward).
//! Poses are `world_from_camera` 4×4 matrices in metres; the relative pose
//! T_{n,t} = P_n⁻¹·P_t maps points of camera t into camera n.

use crate::error::{bad_argument, Error, Result};
use glam::{DMat3, DMat4, DVec3, DVec4};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How far a rotation may be from orthonormal (max |RᵀR − I| entry) before a pose is refused.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-4;

/// Pinhole intrinsics of one view: focal lengths and principal point in pixels (pixel
/// centres at integer (u, v) = (j, i)) and the image size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

/// The largest image width or height, pixels.
pub const MAX_IMAGE_SIDE: u32 = 16384;

impl Intrinsics {
    /// Intrinsics with square pixels, a horizontal field of view of `hfov_degrees` and
    /// the principal point at the image centre ((width−1)/2, (height−1)/2).
    pub fn from_horizontal_fov(width: u32, height: u32, hfov_degrees: f64) -> Result<Intrinsics> {
        if !(hfov_degrees > 0.0 && hfov_degrees < 180.0) {
            return Err(bad_argument("horizontal field of view", "degrees in (0, 180)", hfov_degrees.to_string()));
        }
        let f = width as f64 / 2.0 / (hfov_degrees.to_radians() / 2.0).tan();
        let k = Intrinsics { fx: f, fy: f, cx: (width as f64 - 1.0) / 2.0, cy: (height as f64 - 1.0) / 2.0, width, height };
        k.validate().map_err(Error::InvalidArgument)?;
        Ok(k)
    }

    /// Checks that the focal lengths are finite and positive, the principal point is
    /// finite and the size is non-zero; the message names the field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("intrinsics field `{name}`: expected a finite positive focal length in pixels, got {v}"));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(format!("intrinsics field `{name}`: expected a finite principal point in pixels, got {v}"));
            }
        }
        for (name, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_IMAGE_SIDE {
                return Err(format!("intrinsics field `{name}`: expected 1 to {MAX_IMAGE_SIDE} pixels, got {v}"));
            }
        }
        Ok(())
    }

    /// K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    pub fn k(&self) -> DMat3 {
        DMat3::from_cols(DVec3::new(self.fx, 0.0, 0.0), DVec3::new(0.0, self.fy, 0.0), DVec3::new(self.cx, self.cy, 1.0))
    }

    /// K⁻¹ (exact closed form).
    pub fn k_inv(&self) -> DMat3 {
        DMat3::from_cols(
            DVec3::new(1.0 / self.fx, 0.0, 0.0),
            DVec3::new(0.0, 1.0 / self.fy, 0.0),
            DVec3::new(-self.cx / self.fx, -self.cy / self.fy, 1.0),
        )
    }

    /// The intrinsics of pyramid level `level` (stride 2^level): K_s = diag(2^-s, 2^-s, 1)·K,
    /// and width and height are the number of samples taken with that stride,
    /// ceil(size / 2^s) (exactly halved for even sizes). Errors if the level is so
    /// deep that the stride exceeds 2^31.
    pub fn at_level(&self, level: u32) -> Result<Intrinsics> {
        if level > 31 {
            return Err(bad_argument("pyramid level", "at most 31", level));
        }
        let stride = 1u64 << level;
        let scale = 1.0 / stride as f64;
        let samples = |n: u32| (n as u64).div_ceil(stride) as u32;
        Ok(Intrinsics {
            fx: self.fx * scale,
            fy: self.fy * scale,
            cx: self.cx * scale,
            cy: self.cy * scale,
            width: samples(self.width),
            height: samples(self.height),
        })
    }

    /// Projects a point in camera coordinates to pixel coordinates (u, v); `None` for
    /// points at or behind the camera plane.
    pub fn project(&self, p: DVec3) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// The camera-frame point at pixel (u, v) with depth z along the optical axis.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> DVec3 {
        DVec3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }
}

/// The largest coordinate, metres, a mesh vertex or a camera position may have: the
/// engine renders in f32, whose spacing there is 1/128 m (8 mm); farther out a mesh
/// would render as a blur of merged vertices, or as nothing.
pub const MAX_COORDINATE: f64 = 1e5;

/// The message for a position past [`MAX_COORDINATE`].
pub fn too_far_message(what: &str, value: f64) -> String {
    format!(
        "{what} has a coordinate of {value:e} m; beyond ±{MAX_COORDINATE:e} m f32 positions are coarser than 8 mm: \
         subtract a common offset (e.g. the first pose's position) from the meshes and the poses first"
    )
}

/// Checks that `m` is a rigid transform: finite, last row 0 0 0 1, a rotation block
/// orthonormal within `tolerance` with determinant +1, and a translation within
/// [`MAX_COORDINATE`]. The message says which.
pub fn check_rigid(m: &DMat4, tolerance: f64) -> std::result::Result<(), String> {
    let a = m.to_cols_array();
    if let Some(i) = a.iter().position(|v| !v.is_finite()) {
        return Err(format!("entry (row {}, column {}) is not finite: {}", i % 4, i / 4, a[i]));
    }
    if let Some(&t) = a[12..15].iter().find(|t| t.abs() > MAX_COORDINATE) {
        return Err(too_far_message("the translation", t));
    }
    let last = m.row(3);
    if last != DVec4::new(0.0, 0.0, 0.0, 1.0) {
        return Err(format!("last row must be 0 0 0 1, got {} {} {} {}", last.x, last.y, last.z, last.w));
    }
    check_rotation(&DMat3::from_mat4(*m), tolerance)
}

/// Checks that `r` is a rotation: RᵀR = I within `tolerance` (largest entry error) and det R > 0.
pub fn check_rotation(r: &DMat3, tolerance: f64) -> std::result::Result<(), String> {
    let e = r.transpose() * *r - DMat3::IDENTITY;
    let err = e.to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if err.is_nan() || err > tolerance {
        return Err(format!("rotation block is not orthonormal: |RᵀR − I| reaches {err:.3e} (tolerance {tolerance:.0e})"));
    }
    if r.determinant() <= 0.0 {
        return Err("rotation block has determinant −1 (a reflection, not a rotation)".into());
    }
    Ok(())
}

/// The index (row-major) of the pixel whose centre is nearest to where the camera-frame
/// point `p` (z > 0) projects, if it falls inside a `width`×`height` image: pixel (row
/// i, column j) is centred at (u, v) = (j, i), as DESIGN.md has it.
pub fn nearest_pixel(fx: f64, fy: f64, cx: f64, cy: f64, width: usize, height: usize, p: glam::DVec3) -> Option<usize> {
    let (u, v) = ((fx * p.x / p.z + cx + 0.5).floor(), (fy * p.y / p.z + cy + 0.5).floor());
    (u >= 0.0 && v >= 0.0 && u < width as f64 && v < height as f64).then(|| v as usize * width + u as usize)
}

/// Builds a 4×4 from 16 row-major numbers.
pub fn mat4_from_rows(v: &[f64; 16]) -> DMat4 {
    DMat4::from_cols_array(v).transpose()
}

/// The 16 numbers of `m`, row-major.
pub fn mat4_to_rows(m: &DMat4) -> [f64; 16] {
    m.transpose().to_cols_array()
}

/// Inverse of a rigid transform [R t; 0 1]: [Rᵀ −Rᵀt; 0 1] (exact for rotations).
pub fn rigid_inverse(m: &DMat4) -> DMat4 {
    let r = DMat3::from_mat4(*m).transpose();
    let t = m.w_axis.truncate();
    DMat4::from_mat3_translation(r, -(r * t))
}

/// T_{n,t} = P_n⁻¹·P_t: maps points in camera t's frame into camera n's frame, for
/// `world_from_camera` poses P_n and P_t.
pub fn relative_pose(world_from_n: &DMat4, world_from_t: &DMat4) -> DMat4 {
    rigid_inverse(world_from_n) * *world_from_t
}

/// Reads a `world_from_camera` pose: a text file of exactly 16 whitespace-separated
/// finite numbers, the 4×4 matrix row-major, with last row 0 0 0 1 and an orthonormal
/// rotation (within [`ORTHONORMAL_TOLERANCE`]).
pub fn read_pose(path: &Path) -> Result<DMat4> {
    let text = crate::files::read_text(path, "pose")?;
    parse_pose(&text).map_err(|m| Error::file(path, m))
}

fn parse_pose(text: &str) -> std::result::Result<DMat4, String> {
    let words: Vec<&str> = text.split_whitespace().collect();
    if words.len() != 16 {
        return Err(format!("pose file: expected exactly 16 numbers (a row-major 4×4 world_from_camera), got {}", words.len()));
    }
    let mut v = [0.0; 16];
    for (k, w) in words.iter().enumerate() {
        let x: f64 = w.parse().map_err(|_| format!("pose file: number {} (row {}, column {}): expected a number, got {}", k + 1, k / 4, k % 4, crate::files::excerpt(w)))?;
        if !x.is_finite() {
            return Err(format!("pose file: number {} (row {}, column {}): expected a finite number, got {}", k + 1, k / 4, k % 4, crate::files::excerpt(w)));
        }
        v[k] = x;
    }
    let m = mat4_from_rows(&v);
    check_rigid(&m, ORTHONORMAL_TOLERANCE).map_err(|e| format!("pose file: {e}"))?;
    Ok(m)
}

/// Writes `pose` as 4 lines of 4 numbers (row-major), atomically; [`read_pose`] reads it back exactly.
pub fn write_pose(path: &Path, pose: &DMat4) -> Result<()> {
    let r = mat4_to_rows(pose);
    let mut text = String::new();
    for row in r.chunks(4) {
        let line: Vec<String> = row.iter().map(|x| format!("{x:?}")).collect();
        text.push_str(&line.join(" "));
        text.push('\n');
    }
    crate::files::write_atomically(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    fn some_pose() -> DMat4 {
        DMat4::from_rotation_translation(DQuat::from_euler(glam::EulerRot::ZYX, 0.3, -0.2, 0.9), DVec3::new(1.0, -2.0, 3.5))
    }

    #[test]
    fn k_inverse_and_projection_round_trip() {
        let k = Intrinsics { fx: 144.0, fy: 140.0, cx: 143.5, cy: 47.5, width: 288, height: 96 };
        let i = k.k() * k.k_inv();
        assert!(i.abs_diff_eq(DMat3::IDENTITY, 1e-12));
        let p = k.unproject(10.0, 20.0, 4.0);
        let (u, v) = k.project(p).unwrap();
        assert!((u - 10.0).abs() < 1e-12 && (v - 20.0).abs() < 1e-12);
        assert!(k.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
        // The principal point projects the optical axis.
        assert_eq!(k.project(DVec3::Z), Some((143.5, 47.5)));
    }

    #[test]
    fn pyramid_levels_scale_k_and_size() {
        let k = Intrinsics::from_horizontal_fov(288, 96, 90.0).unwrap();
        assert!((k.fx - 144.0).abs() < 1e-9);
        let k2 = k.at_level(2).unwrap();
        assert_eq!((k2.width, k2.height), (72, 24));
        let expected = DMat3::from_diagonal(DVec3::new(0.25, 0.25, 1.0)) * k.k();
        assert!(k2.k().abs_diff_eq(expected, 1e-12));
        assert_eq!(k.at_level(0).unwrap(), k);
        let odd = Intrinsics { width: 7, height: 13, ..k };
        let o = odd.at_level(1).unwrap();
        assert_eq!((o.width, o.height), (4, 7));
        assert!(k.at_level(32).is_err());
        assert!(Intrinsics::from_horizontal_fov(288, 96, 180.0).is_err());
        assert!(Intrinsics { fx: 0.0, ..k }.validate().unwrap_err().contains("fx"));
        assert!(Intrinsics { height: 0, ..k }.validate().unwrap_err().contains("height"));
    }

    #[test]
    fn relative_pose_maps_camera_t_into_camera_n() {
        let pn = some_pose();
        let pt = DMat4::from_rotation_translation(DQuat::from_rotation_y(0.4), DVec3::new(0.5, 0.1, -0.3));
        let t_nt = relative_pose(&pn, &pt);
        let x_t = DVec3::new(0.3, -0.7, 5.0);
        let world = pt.transform_point3(x_t);
        let x_n = pn.inverse().transform_point3(world);
        assert!(t_nt.transform_point3(x_t).abs_diff_eq(x_n, 1e-12));
        assert!(relative_pose(&pn, &pn).abs_diff_eq(DMat4::IDENTITY, 1e-12));
        assert!(rigid_inverse(&pn).abs_diff_eq(pn.inverse(), 1e-12));
    }

    #[test]
    fn pose_files_round_trip_and_bad_ones_say_why() {
        let scratch = crate::files::ScratchDir::new("pose").unwrap();
        let dir = scratch.path();
        let path = dir.join("pose.txt");
        let p = some_pose();
        write_pose(&path, &p).unwrap();
        assert_eq!(read_pose(&path).unwrap(), p);

        let cases = [
            ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0", "exactly 16 numbers"),
            ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 5", "exactly 16 numbers"),
            ("1 0 0 0 0 1 0 0 0 0 1 x 0 0 0 1", "number 12 (row 2, column 3)"),
            ("1 0 0 0 0 1 0 0 0 0 1 NaN 0 0 0 1", "finite"),
            ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1", "last row must be 0 0 0 1"),
            ("1 0.1 0 0 0 1 0 0 0 0 1 0 0 0 0 1", "not orthonormal"),
            ("-1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", "reflection"),
        ];
        for (text, want) in cases {
            std::fs::write(&path, text).unwrap();
            let e = read_pose(&path).unwrap_err().to_string();
            assert!(e.contains("pose.txt") && e.contains(want), "{text:?}: {e}");
        }
        let e = read_pose(&dir.join("missing.txt")).unwrap_err().to_string();
        assert!(e.contains("missing.txt") && e.contains("cannot read"), "{e}");
    }
}
