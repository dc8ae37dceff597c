//! The view rig: the cameras rendered at every trajectory sample, each with its pose
//! relative to the vehicle and its intrinsics. Read from and written to TOML; see
//! docs/rig.md for the file format, the vehicle frame and the default rig.
//!
//! Vehicle frame: x forward, y left, z up (ROS REP 103), origin at the trajectory
//! point. Each view's `rotation` is the 3×3 `vehicle_from_camera` rotation, row-major
//! (its columns are the camera's OpenCV x, y, z axes expressed in the vehicle frame),
//! and `translation` is the camera centre in the vehicle frame, in metres.

use super::camera::{check_rotation, Intrinsics, ORTHONORMAL_TOLERANCE};
use crate::error::{shorten, Error, Result};
use crate::files::excerpt;
use glam::{DMat3, DMat4, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Default image size (the paper's 96×288: height × width).
pub const DEFAULT_WIDTH: u32 = 288;
pub const DEFAULT_HEIGHT: u32 = 96;
/// Default horizontal field of view, degrees (fx = fy = 144 px at width 288).
pub const DEFAULT_HFOV_DEGREES: f64 = 90.0;

/// Which frame the poses of a trajectory file describe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseFrame {
    /// OpenCV camera axes (x right, y down, z forward), as KITTI and TUM ground-truth
    /// poses are: the vehicle is x forward = camera z, y left = camera −x, z up = camera −y.
    Camera,
    /// The vehicle frame itself (x forward, y left, z up).
    Vehicle,
}

impl PoseFrame {
    /// The rotation taking vehicle-frame coordinates into the trajectory's pose frame,
    /// so that world_from_vehicle = world_from_pose · pose_from_vehicle.
    pub fn pose_from_vehicle(self) -> DMat4 {
        match self {
            PoseFrame::Vehicle => DMat4::IDENTITY,
            PoseFrame::Camera => DMat4::from_mat3(DMat3::from_cols(DVec3::Z, DVec3::NEG_X, DVec3::NEG_Y)),
        }
    }
}

/// One camera of the rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigView {
    pub name: String,
    /// vehicle_from_camera rotation, row-major: rotation[r][c].
    pub rotation: [[f64; 3]; 3],
    /// Camera centre in the vehicle frame, metres.
    pub translation: [f64; 3],
    pub intrinsics: Intrinsics,
}

impl RigView {
    /// A view at `translation` whose optical axis points along `forward` (vehicle frame)
    /// and whose image "down" is as close as possible to `down` (OpenCV: x = down × z, y = z × x).
    pub fn looking(name: &str, translation: DVec3, forward: DVec3, down: DVec3, intrinsics: Intrinsics) -> Result<RigView> {
        let view = RigView::looking_unchecked(name, translation, forward, down, intrinsics);
        view.validate(0).map_err(|e| Error::InvalidArgument(format!("{e} (is `down` parallel to `forward`?)")))?;
        Ok(view)
    }

    fn looking_unchecked(name: &str, translation: DVec3, forward: DVec3, down: DVec3, intrinsics: Intrinsics) -> RigView {
        let z = forward.normalize_or_zero();
        let x = down.cross(z).normalize_or_zero();
        let m = DMat3::from_cols(x, z.cross(x), z);
        // `+ 0.0` turns −0.0 into 0.0, so the written file reads cleanly.
        let rows = [0, 1, 2].map(|r| m.row(r).to_array().map(|v| v + 0.0));
        RigView { name: name.into(), rotation: rows, translation: translation.to_array(), intrinsics }
    }

    /// The rotation as a matrix.
    pub fn rotation_matrix(&self) -> DMat3 {
        DMat3::from_cols_array_2d(&self.rotation).transpose()
    }

    /// vehicle_from_camera as a 4×4.
    pub fn vehicle_from_camera(&self) -> DMat4 {
        DMat4::from_mat3_translation(self.rotation_matrix(), DVec3::from_array(self.translation))
    }

    fn validate(&self, index: usize) -> std::result::Result<(), String> {
        let at = format!("view {} ({})", index, excerpt(&self.name));
        if self.name.trim().is_empty() {
            return Err(format!("view {index}: field `name`: expected a non-empty name"));
        }
        // The name is part of the view files' names (`views/000001_NAME_p0.lq.exr`): a rig
        // from elsewhere must not lead a write out of the folder, nor name a file the
        // file system refuses.
        let plain = self.name.len() <= MAX_NAME && self.name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if !plain {
            return Err(format!("{at}: field `name`: expected 1 to {MAX_NAME} letters, digits, '-', '_' and '.' (it names the view's files)"));
        }
        if let Some(v) = self.rotation.iter().flatten().find(|v| !v.is_finite()) {
            return Err(format!("{at}: field `rotation`: expected finite numbers, got {v}"));
        }
        check_rotation(&self.rotation_matrix(), ORTHONORMAL_TOLERANCE)
            .map_err(|e| format!("{at}: field `rotation` (vehicle_from_camera, row-major 3×3): {e}"))?;
        if let Some(v) = self.translation.iter().find(|v| !v.is_finite()) {
            return Err(format!("{at}: field `translation`: expected finite metres, got {v}"));
        }
        self.intrinsics.validate().map_err(|e| format!("{at}: {e}"))
    }
}

/// The longest name of a rig view (its files' names add 20 characters; file systems take 255).
pub const MAX_NAME: usize = 64;

/// The built-in rig of the 48×144 presets (tiny, small): rigs/default-48x144.toml.
pub const RIG_48X144: &str = include_str!("../../rigs/default-48x144.toml");

/// The rig: the frame the trajectory's poses describe, and the views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rig {
    pub pose_frame: PoseFrame,
    #[serde(rename = "view")]
    pub views: Vec<RigView>,
}

impl Default for Rig {
    /// The paper's four views at 96×288 (see docs/rig.md): left, right and back look
    /// outwards, pitched 10° down; top looks straight down from 3 m above the vehicle
    /// origin, image up = forward. All share 90° horizontal field of view.
    fn default() -> Self {
        let k = Intrinsics {
            fx: 144.0,
            fy: 144.0,
            cx: (DEFAULT_WIDTH as f64 - 1.0) / 2.0,
            cy: (DEFAULT_HEIGHT as f64 - 1.0) / 2.0,
            width: DEFAULT_WIDTH,
            height: DEFAULT_HEIGHT,
        };
        let (s, c) = 10f64.to_radians().sin_cos();
        let outwards = |dir: DVec3| dir * c - DVec3::Z * s;
        let views = [
            ("left", DVec3::new(0.0, 0.8, 0.0), outwards(DVec3::Y), DVec3::NEG_Z),
            ("right", DVec3::new(0.0, -0.8, 0.0), outwards(DVec3::NEG_Y), DVec3::NEG_Z),
            ("back", DVec3::new(-1.5, 0.0, 0.0), outwards(DVec3::NEG_X), DVec3::NEG_Z),
            ("top", DVec3::new(0.0, 0.0, 3.0), DVec3::NEG_Z, DVec3::NEG_X),
        ];
        let views = views
            .into_iter()
            .map(|(name, t, f, d)| RigView::looking_unchecked(name, t, f, d, k))
            .collect();
        Rig { pose_frame: PoseFrame::Camera, views }
    }
}

impl Rig {
    /// Reads a rig TOML file (format in docs/rig.md), checking every view.
    pub fn load(path: &Path) -> Result<Rig> {
        let text = crate::files::read_text(path, "rig")?;
        Rig::from_toml(&text).map_err(|m| Error::file(path, m))
    }

    /// Parses and checks a rig from TOML text; the message names the field.
    pub fn from_toml(text: &str) -> std::result::Result<Rig, String> {
        let rig: Rig = toml::from_str(text).map_err(|e| format!("not a valid rig file: {}", shorten(e)))?;
        rig.validate()?;
        Ok(rig)
    }

    /// Checks the rig: at least one view, unique names, rotations orthonormal, finite
    /// translations, valid intrinsics.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.views.is_empty() {
            return Err("expected at least one [[view]]".into());
        }
        for (i, v) in self.views.iter().enumerate() {
            v.validate(i)?;
            if let Some(j) = self.views[..i].iter().position(|w| w.name == v.name) {
                return Err(format!("view {i}: field `name`: {} is already the name of view {j}; names must be unique", excerpt(&v.name)));
            }
        }
        Ok(())
    }

    /// The rig as TOML, with a comment header explaining the fields; [`Rig::from_toml`]
    /// reads it back identically.
    pub fn to_toml(&self) -> Result<String> {
        let body = toml::to_string(self).map_err(|e| Error::Internal(format!("cannot write the rig as TOML: {e}")))?;
        Ok(format!(
            "# mvrefine view rig (docs/rig.md).\n\
             # pose_frame: \"camera\" = trajectory poses use OpenCV camera axes (KITTI/TUM ground truth),\n\
             #             \"vehicle\" = trajectory poses use the vehicle frame (x forward, y left, z up).\n\
             # rotation: vehicle_from_camera, row-major 3x3 (columns = camera x right, y down, z forward\n\
             #           in the vehicle frame); translation: camera centre in the vehicle frame, metres.\n\
             # intrinsics: pixels, pixel centres at (u, v) = (column, row).\n\n{body}"
        ))
    }

    /// The built-in rig of views of `height`×`width`: the paper's at 96×288, the
    /// 48×144 presets' (rigs/default-48x144.toml) at 48×144; `None` for other sizes.
    pub fn built_in(height: usize, width: usize) -> Option<Rig> {
        match (height, width) {
            (h, w) if (h, w) == (DEFAULT_HEIGHT as usize, DEFAULT_WIDTH as usize) => Some(Rig::default()),
            (48, 144) => Some(Rig::from_toml(RIG_48X144).expect("rigs/default-48x144.toml is a valid rig")),
            _ => None,
        }
    }

    /// Index of the view called `name`.
    pub fn view_index(&self, name: &str) -> Option<usize> {
        self.views.iter().position(|v| v.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_rig_looks_outwards_and_down() {
        let rig = Rig::default();
        assert_eq!(rig.views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(), ["left", "right", "back", "top"]);
        rig.validate().unwrap();
        let axis = |name: &str| rig.views[rig.view_index(name).unwrap()].rotation_matrix().z_axis;
        assert!(axis("left").y > 0.9 && axis("left").z < 0.0);
        assert!(axis("right").y < -0.9);
        assert!(axis("back").x < -0.9);
        assert!(axis("top").abs_diff_eq(DVec3::NEG_Z, 1e-12));
        // Top: image up is forward, image right is the vehicle's right.
        let top = rig.views[3].rotation_matrix();
        assert!(top.y_axis.abs_diff_eq(DVec3::NEG_X, 1e-12) && top.x_axis.abs_diff_eq(DVec3::NEG_Y, 1e-12));
        // Side cameras keep the image upright (camera y has a downward component).
        assert!(rig.views[0].rotation_matrix().y_axis.z < -0.9);
        let k = rig.views[0].intrinsics;
        assert_eq!((k.width, k.height, k.fx, k.cx, k.cy), (288, 96, 144.0, 143.5, 47.5));
    }

    #[test]
    fn docs_show_the_default_rig() {
        let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/rig.md")).unwrap();
        let toml = Rig::default().to_toml().unwrap();
        assert!(doc.contains(&toml), "docs/rig.md must show Rig::default().to_toml() verbatim:\n{toml}");
    }

    #[test]
    fn camera_pose_frame_maps_vehicle_axes() {
        let m = PoseFrame::Camera.pose_from_vehicle();
        assert!(m.transform_vector3(DVec3::X).abs_diff_eq(DVec3::Z, 1e-12)); // forward = camera z
        assert!(m.transform_vector3(DVec3::Z).abs_diff_eq(DVec3::NEG_Y, 1e-12)); // up = camera −y
    }

    #[test]
    fn toml_round_trips_and_bad_rigs_name_the_field() {
        let rig = Rig::default();
        let text = rig.to_toml().unwrap();
        assert_eq!(Rig::from_toml(&text).unwrap(), rig);
        let bad = text.replacen("name = \"right\"", "name = \"left\"", 1);
        assert!(Rig::from_toml(&bad).unwrap_err().contains("unique"));
        let mut r = rig.clone();
        r.views[1].rotation[0][0] = 2.0;
        assert!(Rig::from_toml(&r.to_toml().unwrap()).unwrap_err().contains("view 1 (\"right\"): field `rotation`"));
        let mut r = rig.clone();
        r.views[2].intrinsics.fy = -1.0;
        assert!(Rig::from_toml(&r.to_toml().unwrap()).unwrap_err().contains("fy"));
        assert!(Rig::from_toml("pose_frame = \"camera\"\nview = []\n").unwrap_err().contains("at least one"));
        assert!(Rig::from_toml("pose_frame = \"sideways\"\nview = []\n").unwrap_err().contains("pose_frame"));
        let extra = text.replacen("[[view]]", "[[view]]\nfov = 3", 1);
        assert!(Rig::from_toml(&extra).unwrap_err().contains("fov"));
    }
}
