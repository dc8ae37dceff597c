//! Triangle meshes with per-vertex colours: loading OBJ (obj.rs, read here; material
//! libraries through tobj) and PLY (ply.rs, through `ply-rs-bw`: ASCII and binary of
//! either byte order), checking them, and writing OBJ with vertex colours (PLY
//! writing: [`super::ply_write`]).
//!
//! Real meshes are untidy, and a mesh loads when it has at least one usable triangle.
//! Polygons are fan-triangulated; what cannot be drawn is skipped and counted, and each
//! kind is one warning of [`Mesh::load_with_warnings`] (which the CLI prints as
//! `warning: FILE: MESSAGE`; [`Mesh::load`] logs them):
//!
//! * faces of fewer than 3 vertices (`skipped 201 faces of fewer than 3 vertices`);
//! * a face that repeats a vertex loses the repeats and is kept where 3 or more
//!   distinct vertices remain, skipped otherwise;
//! * triangles of zero area (the cross product of two edges exactly 0 in f64:
//!   collinear or coincident corners; no tolerance);
//! * OBJ: line (`l`) and point (`p`) elements, statements it does not know (`vp`,
//!   free-form curves and surfaces, ...; `o`, `g`, `s`, `mg` are read and mean nothing
//!   for a triangle mesh), a material library that is missing, or a material none
//!   defines (those faces are grey); PLY: elements other than `vertex`, `face` and
//!   `tristrips` (extra properties are ignored without a word).
//!
//! Used as such tools use them: OBJ `v x y z r g b` vertex colours (else the diffuse
//! colour `Kd` of the face's material, else grey 0.5), `v x y z w` (divided by w),
//! negative indices (counted back from the last element defined); PLY vertex colours
//! (`red`, `green`, `blue`: integers 0–255, ushort, or floats in [0, 1]), face lists of
//! any integer count and item type, and `tristrips` (-1 restarts a strip; the
//! degenerate triangles that join strips are dropped silently).
//!
//! Errors name the file and the line, vertex or face at fault and what was expected:
//! a number that is not one, a non-finite or too distant position, an index out of
//! range (also a negative one once resolved), a colour outside [0, 1], a material
//! library that is present but malformed, and a file with no usable triangle at all.
//! Every check is linear in the size of the mesh.

use crate::error::{bad_argument, Error, Result};
use std::path::Path;
use std::io::Write;

mod obj;
mod ply;

/// Whether a triangle's corners span an area: the cross product of two edges is not
/// exactly 0 in f64 (the loaders' test; collinear or coincident corners, which an edge
/// collapse can leave, would be skipped with a warning by every reader of the file).
pub fn spans_area(corners: [[f32; 3]; 3]) -> bool {
    let [a, b, c] = corners.map(|p| glam::DVec3::from_array(p.map(f64::from)));
    (b - a).cross(c - a) != glam::DVec3::ZERO
}

/// Colour given to vertices of files that carry none.
pub const DEFAULT_GREY: [f32; 3] = [0.5, 0.5, 0.5];

/// A triangle mesh: vertex positions (metres), per-vertex colours in [0, 1], and
/// triangles as indices into the vertices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    pub colors: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Loads an OBJ or PLY file (chosen by the extension, case-insensitive) and checks
    /// it; what was skipped is logged (`log::warn!`, one line per kind, naming the
    /// file). [`Mesh::load_with_warnings`] returns those lines instead.
    pub fn load(path: &Path) -> Result<Mesh> {
        Mesh::load_logging(path, true)
    }

    /// [`Mesh::load`], logging the warnings only if `log`: in a job of several ranks,
    /// only the one that speaks for the job says them.
    pub fn load_logging(path: &Path, log: bool) -> Result<Mesh> {
        let (mesh, warnings) = Mesh::load_with_warnings(path)?;
        for w in warnings.iter().filter(|_| log) {
            log::warn!("{}: {w}", path.display());
        }
        Ok(mesh)
    }

    /// [`Mesh::load`], with the warnings returned rather than logged: one line per kind
    /// of thing skipped (module docs), e.g. `skipped 201 faces of fewer than 3
    /// vertices`, without the file's name.
    pub fn load_with_warnings(path: &Path) -> Result<(Mesh, Vec<String>)> {
        if path.is_dir() {
            return Err(Error::file(path, "is a folder; expected a mesh file (.obj or .ply)"));
        }
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        let (mesh, warnings) = match ext.as_str() {
            "obj" => obj::load(path)?,
            "ply" => ply::load(path)?,
            _ => return Err(Error::file(path, format!("unknown mesh format {ext:?}: expected a .obj or .ply file"))),
        };
        mesh.validate().map_err(|m| Error::file(path, m))?;
        Ok((mesh, warnings))
    }

    /// A mesh from flat host arrays: `positions` x, y, z per vertex (metres), `colors`
    /// r, g, b in [0, 1] per vertex (None: grey 0.5), `triangles` three vertex indices
    /// each; checked like a loaded file.
    pub fn from_slices(positions: &[f32], colors: Option<&[f32]>, triangles: &[u32]) -> Result<Mesh> {
        let triples = |name: &str, v: &[f32]| -> Result<Vec<[f32; 3]>> {
            if !v.len().is_multiple_of(3) {
                return Err(bad_argument(format!("mesh: number of {name} values"), "a multiple of 3 (three a vertex)", v.len()));
            }
            Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        };
        let positions = triples("position", positions)?;
        let colors = match colors {
            Some(c) => triples("colour", c)?,
            None => vec![DEFAULT_GREY; positions.len()],
        };
        if !triangles.len().is_multiple_of(3) {
            return Err(bad_argument("mesh: number of triangle indices", "a multiple of 3 (three a triangle)", triangles.len()));
        }
        let mesh = Mesh { positions, colors, triangles: triangles.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect() };
        mesh.validate().map_err(|m| Error::InvalidArgument(format!("mesh: {m}")))?;
        Ok(mesh)
    }

    /// Checks that the mesh has triangles, one colour per vertex, finite positions,
    /// colours in [0, 1] and indices in range; the message names the vertex or triangle.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.triangles.is_empty() {
            return Err("the mesh has no triangles".into());
        }
        if self.colors.len() != self.positions.len() {
            return Err(format!("{} colours for {} vertices; expected one colour per vertex", self.colors.len(), self.positions.len()));
        }
        if let Some(i) = self.positions.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(format!("vertex {i}: position {:?} is not finite", self.positions[i]));
        }
        let max = crate::geometry::camera::MAX_COORDINATE;
        if let Some(i) = self.positions.iter().position(|p| p.iter().any(|v| f64::from(v.abs()) > max)) {
            let far = self.positions[i].iter().copied().fold(0.0f32, |m, v| if v.abs() > m.abs() { v } else { m });
            return Err(crate::geometry::camera::too_far_message(&format!("vertex {i}"), f64::from(far)));
        }
        if let Some(i) = self.colors.iter().position(|c| !c.iter().all(|v| (0.0..=1.0).contains(v))) {
            return Err(format!("vertex {i}: colour {:?} is outside [0, 1]", self.colors[i]));
        }
        let n = self.positions.len();
        if let Some(f) = self.triangles.iter().position(|t| t.iter().any(|&i| i as usize >= n)) {
            return Err(format!("triangle {f}: indices {:?} out of range for {n} vertices", self.triangles[f]));
        }
        Ok(())
    }

    /// Smallest and largest corner of the axis-aligned bounding box of the vertices.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &self.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }

    /// Appends `other`, re-indexing its triangles.
    pub fn append(&mut self, other: &Mesh) -> Result<()> {
        let base = index_u32(self.positions.len() + other.positions.len()).map(|_| self.positions.len() as u32)?;
        self.positions.extend_from_slice(&other.positions);
        self.colors.extend_from_slice(&other.colors);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        Ok(())
    }

    /// Removes vertices no triangle uses (left behind by dropped triangles), keeping the
    /// order of the rest.
    pub fn drop_unused_vertices(&mut self) {
        let mut new_index = vec![u32::MAX; self.positions.len()];
        for t in &self.triangles {
            for &v in t {
                new_index[v as usize] = 0;
            }
        }
        let mut next = 0u32;
        let (mut positions, mut colors) = (Vec::new(), Vec::new());
        for (i, slot) in new_index.iter_mut().enumerate() {
            if *slot == 0 {
                *slot = next;
                next += 1;
                positions.push(self.positions[i]);
                colors.push(self.colors[i]);
            }
        }
        for t in &mut self.triangles {
            *t = t.map(|v| new_index[v as usize]);
        }
        self.positions = positions;
        self.colors = colors;
    }

    /// The mesh with vertices at the same position welded (the simplifier collapses
    /// edges of a connected surface), then simplified to `keep_fraction` of its
    /// triangles (0: as few as the error allows; 1 or more: welded only) where the
    /// surface moves by at most `error` metres (meshoptimizer's quadric edge collapse,
    /// absolute error). Collapses can leave zero-area triangles and unused vertices:
    /// [`Mesh::without_degenerate_triangles`] drops them.
    pub fn simplified(&self, keep_fraction: f64, error: f64) -> Mesh {
        let indices: Vec<u32> = self.triangles.iter().flatten().copied().collect();
        let (count, remap) = meshopt::generate_vertex_remap(&self.positions, Some(&indices));
        let positions = meshopt::remap_vertex_buffer(&self.positions, count, &remap);
        let colors = meshopt::remap_vertex_buffer(&self.colors, count, &remap);
        let indices = meshopt::remap_index_buffer(Some(&indices), count, &remap);
        let indices = if keep_fraction < 1.0 {
            let target = ((indices.len() / 3) as f64 * keep_fraction).round() as usize * 3;
            meshopt::simplify_decoder(&indices, &positions, target, error as f32, meshopt::SimplifyOptions::ErrorAbsolute, None)
        } else {
            indices
        };
        let triangles = indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        Mesh { positions, colors, triangles }
    }

    /// The mesh without triangles of zero area ([`spans_area`]) and the vertices no
    /// triangle uses any more.
    pub fn without_degenerate_triangles(mut self) -> Mesh {
        let positions = &self.positions;
        self.triangles.retain(|t| spans_area(t.map(|i| positions[i as usize])));
        self.drop_unused_vertices();
        self
    }

    /// Writes the mesh as OBJ, atomically: `v x y z r g b` lines (vertex colours, read by
    /// MeshLab, Blender and tobj) then `f a b c` lines (1-based).
    pub fn write_obj(&self, path: &Path) -> Result<()> {
        crate::files::write_atomically_with(path, |w| {
            writeln!(w, "# mvrefine mesh: {} vertices, {} triangles", self.positions.len(), self.triangles.len())?;
            for (p, c) in self.positions.iter().zip(&self.colors) {
                writeln!(w, "v {} {} {} {} {} {}", p[0], p[1], p[2], c[0], c[1], c[2])?;
            }
            for t in &self.triangles {
                writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
            Ok(())
        })
    }
}

fn index_u32(n: usize) -> Result<u32> {
    u32::try_from(n).map_err(|_| Error::InvalidArgument(format!("{n} vertices exceed the 2^32 a mesh can index")))
}

/// `n` and the noun, plural unless n is 1: "1 face", "3 faces".
fn count(n: usize, noun: &str) -> String {
    format!("{n} {noun}{}", if n == 1 { "" } else { "s" })
}

/// Turns a file's faces into the triangles of a mesh whose positions and colours the
/// format's reader fills: polygons as fans from their first corner, with what cannot be
/// drawn skipped and counted for the warnings (module docs).
#[derive(Default)]
struct Triangles {
    pub mesh: Mesh,
    /// Faces read (polygons, and strip triangles of three distinct vertices).
    faces: usize,
    too_few: usize,
    repeats_kept: usize,
    repeats_skipped: usize,
    zero_area: usize,
    /// A polygon's corners without its repeats.
    distinct: Vec<u32>,
}

impl Triangles {
    /// Adds a polygon of vertex indices (in range, the reader checked).
    pub fn polygon(&mut self, corners: &[u32]) {
        self.faces += 1;
        if corners.len() < 3 {
            self.too_few += 1;
            return;
        }
        let mut distinct = std::mem::take(&mut self.distinct);
        let repeats = first_occurrences(corners, &mut distinct);
        let corners = if repeats { &distinct[..] } else { corners };
        // Fewer than 3 corners left: only repeats take them below 3.
        if corners.len() < 3 {
            self.repeats_skipped += 1;
        } else {
            self.repeats_kept += usize::from(repeats);
            for k in 2..corners.len() {
                self.triangle([corners[0], corners[k - 1], corners[k]]);
            }
        }
        self.distinct = distinct;
    }

    /// Adds one triangle of a strip: one that repeats a vertex joins two strips and is
    /// dropped without a word; the others count as faces.
    pub fn strip_triangle(&mut self, t: [u32; 3]) {
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            self.faces += 1;
            self.triangle(t);
        }
    }

    /// Keeps a triangle of three distinct vertices unless its area is exactly zero.
    fn triangle(&mut self, t: [u32; 3]) {
        if spans_area(t.map(|i| self.mesh.positions[i as usize])) {
            self.mesh.triangles.push(t);
        } else {
            self.zero_area += 1;
        }
    }

    /// The mesh and its warnings (the face kinds, then the reader's `more`), or the
    /// error of a file with nothing to draw.
    pub fn finish(self, path: &Path, more: Vec<String>) -> Result<(Mesh, Vec<String>)> {
        let mut warnings = Vec::new();
        if self.too_few > 0 {
            warnings.push(format!("skipped {} of fewer than 3 vertices", count(self.too_few, "face")));
        }
        let repeat = |n: usize| format!("{} that {} a vertex", count(n, "face"), if n == 1 { "repeats" } else { "repeat" });
        if self.repeats_skipped > 0 {
            warnings.push(format!("skipped {} (fewer than 3 distinct vertices)", repeat(self.repeats_skipped)));
        }
        if self.repeats_kept > 0 {
            warnings.push(format!("kept {}, without the repeats", repeat(self.repeats_kept)));
        }
        if self.zero_area > 0 {
            warnings.push(format!("skipped {}", count(self.zero_area, "zero-area triangle")));
        }
        warnings.extend(more);
        if self.mesh.triangles.is_empty() {
            let mut message = match self.faces {
                0 => "no usable triangles: the file has no faces".to_string(),
                n => format!("no usable triangles: 0 of {} had 3 distinct vertices and non-zero area", count(n, "face")),
            };
            if !warnings.is_empty() {
                message += &format!(" ({})", warnings.join("; "));
            }
            return Err(Error::file(path, message));
        }
        Ok((self.mesh, warnings))
    }
}

/// Fills `out` with the first occurrence of each vertex of `corners`, in order, if
/// `corners` repeats one (true); false, `out` untouched, if it does not.
fn first_occurrences(corners: &[u32], out: &mut Vec<u32>) -> bool {
    // Pairwise for the usual few corners; a set for long polygons, which a hostile file
    // can make millions of corners long.
    let repeats = if corners.len() <= 32 {
        corners.iter().enumerate().any(|(k, c)| corners[..k].contains(c))
    } else {
        let mut seen = std::collections::HashSet::with_capacity(corners.len());
        !corners.iter().all(|c| seen.insert(*c))
    };
    if repeats {
        out.clear();
        let mut seen = std::collections::HashSet::with_capacity(corners.len());
        out.extend(corners.iter().filter(|c| seen.insert(**c)));
    }
    repeats
}

#[cfg(test)]
pub(super) mod testing {
    use super::Mesh;
    use crate::files::ScratchDir;
    use std::path::{Path, PathBuf};

    /// A scratch folder for the test's files.
    pub struct Dir(ScratchDir);

    impl Dir {
        pub fn new(tag: &str) -> Dir {
            Dir(ScratchDir::new(tag).unwrap())
        }
        pub fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
            self.0.write(name, bytes).unwrap()
        }
        pub fn join(&self, name: &str) -> PathBuf {
            self.0.path().join(name)
        }
    }

    /// A PLY header: 4 vertices with uchar colours, 1 face of a uchar-int list.
    pub const PLY_HEADER: &str = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

    pub fn err(path: &Path) -> String {
        Mesh::load(path).unwrap_err().to_string()
    }

    /// The mesh of `name` written with `bytes`, and its warnings.
    pub fn loaded(d: &Dir, name: &str, bytes: &[u8]) -> (Mesh, Vec<String>) {
        Mesh::load_with_warnings(&d.write(name, bytes)).unwrap_or_else(|e| panic!("{name}: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{err, Dir};
    use super::*;

    /// Corners 0..4 of a unit square, 4 on the line through 0 and 1, 5 on top of 0.
    fn square() -> Triangles {
        let positions = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        Triangles { mesh: Mesh { colors: vec![DEFAULT_GREY; positions.len()], positions, triangles: Vec::new() }, ..Triangles::default() }
    }

    #[test]
    fn polygons_are_fans_without_what_cannot_be_drawn() {
        let mut t = square();
        t.polygon(&[0, 1, 2, 3]);
        t.polygon(&[0, 1]);
        t.polygon(&[]);
        t.polygon(&[0, 1, 1, 2]); // kept as 0 1 2
        t.polygon(&[2, 2, 3]); // 2 distinct: skipped
        t.polygon(&[0, 1, 4]); // collinear
        t.polygon(&[0, 5, 2]); // 0 and 5 coincide
        t.polygon(&[0, 4, 1, 2]); // fan (0 4 1) collinear, (0 1 2) kept
        let d = Dir::new("fans");
        let (mesh, warnings) = t.finish(&d.join("x.obj"), vec!["and this".into()]).unwrap();
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 1, 2]]);
        assert_eq!(
            warnings,
            [
                "skipped 2 faces of fewer than 3 vertices",
                "skipped 1 face that repeats a vertex (fewer than 3 distinct vertices)",
                "kept 1 face that repeats a vertex, without the repeats",
                "skipped 3 zero-area triangles",
                "and this",
            ]
        );
    }

    #[test]
    fn a_long_polygon_loses_its_repeats_in_order() {
        let mut t = square();
        let corners: Vec<u32> = (0..100).map(|k| [0, 1, 2, 3][k % 4]).collect();
        t.polygon(&corners);
        assert_eq!(t.mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(t.repeats_kept, 1);
        let mut out = Vec::new();
        assert!(!first_occurrences(&(0..1000).collect::<Vec<u32>>(), &mut out) && out.is_empty());
    }

    #[test]
    fn nothing_to_draw_is_an_error_that_says_why() {
        let d = Dir::new("nothing");
        let mut t = square();
        t.polygon(&[0, 1]);
        t.polygon(&[0, 1, 4]);
        let e = t.finish(&d.join("flat.ply"), Vec::new()).unwrap_err().to_string();
        assert!(e.contains("flat.ply") && e.contains("no usable triangles: 0 of 2 faces had 3 distinct vertices and non-zero area (skipped 1 face of fewer than 3 vertices; skipped 1 zero-area triangle)"), "{e}");
        let e = square().finish(&d.join("none.obj"), Vec::new()).unwrap_err().to_string();
        assert!(e.contains("no usable triangles: the file has no faces"), "{e}");
    }

    #[test]
    fn strips_drop_their_joins_silently() {
        let mut t = square();
        t.strip_triangle([0, 1, 1]);
        t.strip_triangle([0, 1, 2]);
        t.strip_triangle([0, 1, 4]);
        assert_eq!((t.faces, t.zero_area, t.mesh.triangles.clone()), (2, 1, vec![[0, 1, 2]]));
    }

    #[test]
    fn the_file_kind_comes_from_the_extension() {
        let d = Dir::new("kind");
        assert!(err(&d.join("missing.obj")).contains("cannot read the mesh: No such file"));
        assert!(err(&d.write("x.stl", b"solid")).contains("expected a .obj or .ply"));
        std::fs::create_dir(d.join("folder.obj")).unwrap();
        assert!(err(&d.join("folder.obj")).contains("is a folder"));
        let p = d.write("UPPER.OBJ", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        assert_eq!(Mesh::load(&p).unwrap().triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn mutated_files_never_panic() {
        use rand::{Rng, SeedableRng};
        let d = Dir::new("fuzz");
        d.write("m.mtl", b"newmtl a\nKd 0.1 0.2 0.3\nKa 1 1 1\n");
        let obj = b"mtllib m.mtl\no a\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nvt 0 0\nvn 0 0 1\nusemtl a\nf 1/1/1 2/1/1 3/1/1 4/1/1\ng b\nf -1 -2 -3\n".to_vec();
        let ply = format!("{}0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n4 0 1 2 3\n", super::testing::PLY_HEADER).into_bytes();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let alphabet = b" \n/-.0123456789vfnatelx#";
        for (name, original) in [("f.obj", &obj), ("f.ply", &ply)] {
            for _ in 0..300 {
                let mut bytes = original.clone();
                for _ in 0..rng.random_range(1..4) {
                    let at = rng.random_range(0..bytes.len());
                    match rng.random_range(0..3) {
                        0 => bytes[at] = alphabet[rng.random_range(0..alphabet.len())],
                        1 => {
                            bytes.remove(at);
                        }
                        _ => bytes.insert(at, alphabet[rng.random_range(0..alphabet.len())]),
                    }
                }
                let p = d.write(name, &bytes);
                if let Ok(m) = Mesh::load(&p) {
                    m.validate().unwrap();
                }
            }
        }
    }

    #[test]
    fn write_obj_round_trips() {
        let d = Dir::new("write");
        let m = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.5, 0.0, -2.25], [0.0, 1.0, 1e-3]],
            colors: vec![[0.1, 0.2, 0.3], [1.0, 1.0, 1.0], [0.0, 0.5, 0.25]],
            triangles: vec![[0, 1, 2], [2, 1, 0]],
        };
        let p = d.join("out.obj");
        m.write_obj(&p).unwrap();
        assert_eq!(Mesh::load_with_warnings(&p).unwrap(), (m.clone(), Vec::new()));
        let mut twice = m.clone();
        twice.append(&m).unwrap();
        assert_eq!(twice.triangles[3], [5, 4, 3]);
        assert!(Mesh { triangles: vec![[0, 1, 3]], ..m.clone() }.validate().unwrap_err().contains("triangle 0"));
        assert!(Mesh { triangles: vec![], ..m }.validate().unwrap_err().contains("no triangles"));
    }
}
