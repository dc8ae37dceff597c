//! Triangle meshes with per-vertex colours: loading OBJ (through `tobj`) and PLY (through
//! `ply-rs-bw`, ASCII and binary), checking them, and writing OBJ with vertex colours
//! (PLY writing: [`super::ply_write`]).
//!
//! * OBJ: all models merged into one mesh, polygons triangulated as fans, points and
//!   lines ignored. Colour: the `v x y z r g b` vertex colour where the file has one,
//!   else the diffuse colour (`Kd`) of the face group's material, else grey 0.5.
//! * PLY: element `vertex` with `x`, `y`, `z` (any numeric type) and optional `red`,
//!   `green`, `blue` (integers 0–255, or floats in [0, 1]); element `face` with a list
//!   `vertex_indices` (or `vertex_index`), polygons fan-triangulated. Other elements
//!   and properties are skipped.
//!
//! Every check is linear in the size of the mesh; errors name the file and the vertex,
//! face or line at fault.

use crate::error::{shorten, Error, Result};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Property, PropertyAccess, PropertyAccessResult};
use std::cell::RefCell;
use std::io::{BufRead, BufReader};
use std::path::Path;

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
    /// Loads an OBJ or PLY file (chosen by the extension, case-insensitive) and checks it.
    pub fn load(path: &Path) -> Result<Mesh> {
        if path.is_dir() {
            return Err(Error::file(path, "is a folder; expected a mesh file (.obj or .ply)"));
        }
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        let mesh = match ext.as_str() {
            "obj" => load_obj(path)?,
            "ply" => load_ply(path)?,
            _ => return Err(Error::file(path, format!("unknown mesh format {ext:?}: expected a .obj or .ply file"))),
        };
        mesh.validate().map_err(|m| Error::file(path, m))?;
        Ok(mesh)
    }

    /// A mesh from flat host arrays: `positions` x, y, z per vertex (metres), `colors`
    /// r, g, b in [0, 1] per vertex (None: grey 0.5), `triangles` three vertex indices
    /// each; checked like a loaded file.
    pub fn from_slices(positions: &[f32], colors: Option<&[f32]>, triangles: &[u32]) -> Result<Mesh> {
        let triples = |name: &str, v: &[f32]| -> Result<Vec<[f32; 3]>> {
            if !v.len().is_multiple_of(3) {
                return Err(Error::Invalid(format!("mesh: {} {name} values; expected three a vertex", v.len())));
            }
            Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        };
        let positions = triples("position", positions)?;
        let colors = match colors {
            Some(c) => triples("colour", c)?,
            None => vec![DEFAULT_GREY; positions.len()],
        };
        if !triangles.len().is_multiple_of(3) {
            return Err(Error::Invalid(format!("mesh: {} triangle indices; expected three a triangle", triangles.len())));
        }
        let mesh = Mesh { positions, colors, triangles: triangles.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect() };
        mesh.validate().map_err(|m| Error::Invalid(format!("mesh: {m}")))?;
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
    u32::try_from(n).map_err(|_| Error::Invalid(format!("{n} vertices exceed the 2^32 a mesh can index")))
}

// ---------------------------------------------------------------------------------- OBJ

fn load_obj(path: &Path) -> Result<Mesh> {
    let mut filter = ObjFilter::new(crate::files::open(path, "mesh")?);
    let mut reader = BufReader::with_capacity(1 << 20, &mut filter);
    let options = tobj::LoadOptions { triangulate: true, single_index: false, ignore_points: true, ignore_lines: true };
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    // A material file that is present but malformed is an error; tobj's own parser
    // would panic on a colour line with fewer than three numbers, so those are checked first.
    let mtl_error: RefCell<Option<Error>> = RefCell::new(None);
    let loaded = tobj::load_obj_buf(&mut reader, &options, |mtl| {
        let full = dir.join(mtl);
        let text = std::fs::read_to_string(&full).map_err(|_| tobj::LoadError::OpenFileFailed)?;
        if let Err(m) = check_mtl(&text) {
            *mtl_error.borrow_mut() = Some(Error::file(&full, m));
            return Err(tobj::LoadError::MaterialParseError);
        }
        tobj::load_mtl_buf(&mut text.as_bytes())
    });
    if let Some(e) = mtl_error.into_inner() {
        return Err(e);
    }
    drop(reader);
    if let Some(m) = filter.bad_face.take() {
        return Err(Error::file(path, m));
    }
    let (models, materials) = loaded.map_err(|e| Error::file(path, locate_obj_error(path, &e.to_string())))?;
    let materials = materials.unwrap_or_else(|e| {
        log::warn!("{}: material library not loaded ({e}); faces without vertex colours are grey", path.display());
        Vec::new()
    });

    let vertices: usize = models.iter().map(|m| m.mesh.positions.len() / 3).sum();
    let triangles: usize = models.iter().map(|m| m.mesh.indices.len() / 3).sum();
    index_u32(vertices).map_err(|e| Error::file(path, e))?;
    let mut mesh = Mesh { positions: Vec::with_capacity(vertices), colors: Vec::with_capacity(vertices), triangles: Vec::with_capacity(triangles) };
    for model in &models {
        let m = &model.mesh;
        let base = mesh.positions.len() as u32;
        let count = m.positions.len() / 3;
        mesh.positions.extend(m.positions.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
        if m.vertex_color.len() == m.positions.len() {
            mesh.colors.extend(m.vertex_color.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        } else {
            let diffuse = m.material_id.and_then(|id| materials.get(id)).and_then(|mat| mat.diffuse).unwrap_or(DEFAULT_GREY);
            mesh.colors.extend(std::iter::repeat_n(diffuse, count));
        }
        mesh.triangles.extend(m.indices.chunks_exact(3).map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }
    if mesh.positions.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::file(path, locate_obj_error(path, "vertex position is not finite")));
    }
    if mesh.triangles.is_empty() {
        return Err(Error::file(path, "no faces with three or more vertices: expected a triangle mesh"));
    }
    Ok(mesh)
}

/// What is wrong with the indices `rest` of the `key` (f, l or p) element on `line_no`
/// (`face` is the face count so far), given the counts of v, vt and vn before it.
fn element_index_error(key: &str, rest: &[&str], line_no: usize, face: usize, counts: [usize; 3]) -> Option<String> {
    let what = match key {
        "f" => format!("face {face}"),
        "l" => "line element".into(),
        _ => "point element".into(),
    };
    if rest.is_empty() {
        return Some(format!("line {line_no} ({what}): no vertex indices"));
    }
    for word in rest {
        for ((slot, count), name) in word.split('/').zip(counts).zip(["vertex", "texture coordinate", "normal"]) {
            if slot.is_empty() {
                continue;
            }
            let ok = match slot.parse::<i64>() {
                Ok(i) if i > 0 => i as u64 <= count as u64,
                Ok(i) if i < 0 => i.unsigned_abs() <= count as u64,
                _ => false,
            };
            if !ok {
                return Some(format!(
                    "line {line_no} ({what}): {name} index {} is out of range: expected 1..={count} (or -1..=-{count}) at that point of the file",
                    crate::files::excerpt(slot)
                ));
            }
        }
    }
    None
}

/// The OBJ text as tobj should see it: polylines (`l`) become blank lines, since tobj
/// would take a polyline of three points for a triangle (lines are ignored, as
/// documented); a face of fewer than three vertices (tobj would silently drop it) or an
/// element whose indices are out of range (tobj turns an index of 0 or beyond ±isize
/// into a huge one and then overflows: a panic, or wrong vertices in release builds)
/// stops the read with `bad_face` set.
struct ObjFilter<R> {
    inner: BufReader<R>,
    line: Vec<u8>,
    at: usize,
    line_no: usize,
    /// The v, vt and vn lines so far, and the faces.
    counts: [usize; 3],
    faces: usize,
    bad_face: Option<String>,
}

impl<R: std::io::Read> ObjFilter<R> {
    fn new(inner: R) -> ObjFilter<R> {
        ObjFilter { inner: BufReader::with_capacity(1 << 20, inner), line: Vec::new(), at: 0, line_no: 0, counts: [0; 3], faces: 0, bad_face: None }
    }

    /// Checks the indices of the `key` (f, l or p) element on the current line.
    fn check_indices(&mut self, key: &str) -> std::io::Result<()> {
        // A line that is not UTF-8 is tobj's to refuse.
        let Ok(line) = std::str::from_utf8(&self.line) else { return Ok(()) };
        let rest: Vec<&str> = line.split_whitespace().skip(1).collect();
        match element_index_error(key, &rest, self.line_no, self.faces, self.counts) {
            Some(m) => {
                self.bad_face = Some(m);
                Err(std::io::Error::other("bad element"))
            }
            None => Ok(()),
        }
    }
}

impl<R: std::io::Read> std::io::Read for ObjFilter<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.at == self.line.len() {
            self.line.clear();
            self.at = 0;
            if self.inner.read_until(b'\n', &mut self.line)? == 0 {
                return Ok(0);
            }
            self.line_no += 1;
            let mut words = self.line.split(|b| b.is_ascii_whitespace()).filter(|w| !w.is_empty());
            match words.next() {
                Some(b"v") => self.counts[0] += 1,
                Some(b"vt") => self.counts[1] += 1,
                Some(b"vn") => self.counts[2] += 1,
                Some(b"l") => {
                    self.check_indices("l")?;
                    self.line.clear();
                    self.line.push(b'\n');
                }
                Some(b"f") => {
                    self.faces += 1;
                    let count = words.count();
                    if count < 3 {
                        self.bad_face = Some(format!("line {}: a face of {count} vertices; expected 3 or more", self.line_no));
                        return Err(std::io::Error::other("bad face"));
                    }
                    self.check_indices("f")?;
                }
                Some(b"p") => self.check_indices("p")?,
                _ => {}
            }
        }
        let n = buf.len().min(self.line.len() - self.at);
        buf[..n].copy_from_slice(&self.line[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

/// tobj reports only what kind of error it met; this reads the file again (only on the
/// error path) to say on which line, vertex or face it is.
fn locate_obj_error(path: &Path, kind: &str) -> String {
    let Ok(file) = std::fs::File::open(path) else { return format!("not a valid OBJ file: {kind}") };
    let (mut v, mut vt, mut vn, mut faces) = (0usize, 0usize, 0usize, 0usize);
    let mut first_coloured: Option<bool> = None;
    for (n, line) in BufReader::new(file).lines().enumerate() {
        let Ok(line) = line else { return format!("line {}: not UTF-8 text ({kind})", n + 1) };
        let line_no = n + 1;
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("");
        let rest: Vec<&str> = words.collect();
        let numbers = |need: &[usize]| -> Option<Vec<f32>> {
            let parsed: Option<Vec<f32>> = rest.iter().map(|w| w.parse().ok()).collect();
            parsed.filter(|p| need.contains(&p.len()))
        };
        match key {
            "v" => {
                v += 1;
                let coloured = rest.len() == 6;
                match first_coloured {
                    None => first_coloured = Some(coloured),
                    Some(c) if c != coloured => {
                        return format!(
                            "line {line_no} (vertex {v}): {} but vertex 1 {}; expected colours on every vertex or on none",
                            if coloured { "has a colour" } else { "has no colour" },
                            if c { "has one" } else { "has none" }
                        )
                    }
                    _ => {}
                }
                match numbers(&[3, 4, 6]) {
                    None => return format!("line {line_no} (vertex {v}): expected `v x y z [w | r g b]` with numbers, got {}", crate::files::excerpt(&line)),
                    Some(p) if p.iter().any(|x| !x.is_finite()) => return format!("line {line_no} (vertex {v}): position {:?} is not finite", &p[..3]),
                    Some(p) if p.len() == 4 && p[3] == 0.0 => return format!("line {line_no} (vertex {v}): w = 0"),
                    _ => {}
                }
            }
            "vt" => {
                vt += 1;
                if numbers(&[2, 3]).is_none() {
                    return format!("line {line_no} (texture coordinate {vt}): expected `vt u v [w]` with numbers, got {}", crate::files::excerpt(&line));
                }
            }
            "vn" => {
                vn += 1;
                if numbers(&[3]).is_none() {
                    return format!("line {line_no} (normal {vn}): expected `vn x y z` with numbers, got {}", crate::files::excerpt(&line));
                }
            }
            "f" | "l" => {
                faces += usize::from(key == "f");
                if let Some(m) = element_index_error(key, &rest, line_no, faces, [v, vt, vn]) {
                    return m;
                }
            }
            _ => {}
        }
    }
    format!("not a valid OBJ file: {kind}")
}

/// Checks the colour lines of a material file have three numbers (tobj panics otherwise).
fn check_mtl(text: &str) -> std::result::Result<(), String> {
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if let Some(key @ ("Ka" | "Kd" | "Ks" | "Ke")) = words.next() {
            let values: Vec<&str> = words.collect();
            if values.len() < 3 || values[..3].iter().any(|w| w.parse::<f32>().is_err()) {
                return Err(format!("line {}: `{key}` needs three numbers (r g b), got {}", n + 1, crate::files::excerpt(line.trim())));
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------- PLY

#[derive(Default)]
struct PlyVertex {
    position: [f64; 3],
    color: [f32; 3],
    /// Bit k set: position component k was given; bit 3 + k: colour component k.
    seen: u8,
    /// A colour property had a type or value we cannot use.
    bad_color: Option<String>,
}

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => v as f64,
        Property::UChar(v) => v as f64,
        Property::Short(v) => v as f64,
        Property::UShort(v) => v as f64,
        Property::Int(v) => v as f64,
        Property::UInt(v) => v as f64,
        Property::Float(v) => v as f64,
        Property::Double(v) => v,
        _ => return None,
    })
}

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        PlyVertex::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            "red" | "r" | "diffuse_red" => 3,
            "green" | "g" | "diffuse_green" => 4,
            "blue" | "b" | "diffuse_blue" => 5,
            _ => return PropertyAccessResult::Ignored,
        };
        let Some(value) = scalar(&property) else { return PropertyAccessResult::UnsupportedType };
        if axis < 3 {
            self.position[axis] = value;
        } else {
            let c = match property {
                Property::UChar(v) => v as f32 / 255.0,
                Property::Float(_) | Property::Double(_) if (0.0..=1.0).contains(&value) => value as f32,
                Property::UShort(v) => v as f32 / 65535.0,
                _ => {
                    self.bad_color = Some(format!("colour `{name}` = {value}: expected uchar 0–255, ushort, or a float in [0, 1]"));
                    0.0
                }
            };
            self.color[axis - 3] = c;
        }
        self.seen |= 1 << axis;
        PropertyAccessResult::Set
    }
}

#[derive(Default)]
struct PlyFace {
    indices: Vec<i64>,
    seen: bool,
}

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        PlyFace::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if name != "vertex_indices" && name != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        self.indices = match property {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => return PropertyAccessResult::UnsupportedType,
        };
        self.seen = true;
        PropertyAccessResult::Set
    }
}

/// Skips elements other than vertices and faces.
struct PlySkip;

impl PropertyAccess for PlySkip {
    fn new() -> Self {
        PlySkip
    }
}

fn load_ply(path: &Path) -> Result<Mesh> {
    let fail = |m: String| Error::file(path, m);
    // The first line of a PLY parser error (the rest repeats the input and the grammar), cut.
    let first_line = |e: ply_rs_bw::parser::ParseError| shorten(e.to_string().lines().next().unwrap_or_default());
    let file = crate::files::open(path, "mesh")?;
    let mut reader = Reader::new(BufReader::with_capacity(1 << 20, file));
    let header = Parser::<PlySkip>::new().read_header(&mut reader).map_err(|e| fail(format!("not a valid PLY header: {}", first_line(e))))?;
    let mut vertices: Option<Vec<PlyVertex>> = None;
    let mut faces: Option<Vec<PlyFace>> = None;
    for (name, element) in &header.elements {
        let context = |e: ply_rs_bw::parser::ParseError| fail(format!("element `{}`: malformed or truncated data: {}", shorten(name), first_line(e)));
        match name.as_str() {
            "vertex" => vertices = Some(Parser::<PlyVertex>::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?),
            "face" => faces = Some(Parser::<PlyFace>::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?),
            _ => {
                Parser::<PlySkip>::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?;
            }
        }
    }
    let vertices = vertices.ok_or_else(|| fail("no `vertex` element: expected a PLY mesh with vertices x, y, z".into()))?;
    let faces = faces.ok_or_else(|| fail("no `face` element: expected a triangle mesh, not a point cloud".into()))?;
    index_u32(vertices.len()).map_err(|e| fail(e.to_string()))?;

    let has_color = vertices.first().is_some_and(|v| v.seen & 0b111000 == 0b111000);
    let mut mesh = Mesh { positions: Vec::with_capacity(vertices.len()), colors: Vec::with_capacity(vertices.len()), triangles: Vec::with_capacity(faces.len()) };
    for (i, v) in vertices.iter().enumerate() {
        if v.seen & 0b111 != 0b111 {
            return Err(fail(format!("vertex {i}: expected properties x, y and z")));
        }
        if let Some(m) = &v.bad_color {
            return Err(fail(format!("vertex {i}: {m}")));
        }
        let p = v.position.map(|c| c as f32);
        if !p.iter().all(|c| c.is_finite()) {
            return Err(fail(format!("vertex {i}: position {:?} is not finite", v.position)));
        }
        mesh.positions.push(p);
        mesh.colors.push(if has_color { v.color } else { DEFAULT_GREY });
    }
    let n = vertices.len() as i64;
    for (f, face) in faces.iter().enumerate() {
        if !face.seen {
            return Err(fail(format!("face {f}: expected a list property `vertex_indices` (or `vertex_index`)")));
        }
        if let Some(&bad) = face.indices.iter().find(|&&i| i < 0 || i >= n) {
            return Err(fail(format!("face {f}: vertex index {bad} is out of range: expected 0..{n}")));
        }
        // Polygons as fans; faces of one or two vertices carry no area and are skipped.
        for k in 2..face.indices.len() {
            mesh.triangles.push([face.indices[0] as u32, face.indices[k - 1] as u32, face.indices[k] as u32]);
        }
    }
    if mesh.triangles.is_empty() {
        return Err(fail("no faces with three or more vertices: expected a triangle mesh".into()));
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::ScratchDir;
    use std::path::PathBuf;

    struct Dir(ScratchDir);
    impl Dir {
        fn new(tag: &str) -> Dir {
            Dir(ScratchDir::new(tag).unwrap())
        }
        fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
            self.0.write(name, bytes).unwrap()
        }
        fn join(&self, name: &str) -> PathBuf {
            self.0.path().join(name)
        }
    }

    fn err(path: &Path) -> String {
        Mesh::load(path).unwrap_err().to_string()
    }

    #[test]
    fn obj_vertex_colours_quads_and_merged_models() {
        let d = Dir::new("obj");
        let p = d.write(
            "a.obj",
            b"o first\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nf 1 2 3 4\n\
              o second\nv 0 0 1 0.2 0.2 0.2\nv 1 0 1 0.2 0.2 0.2\nv 1 1 1 0.2 0.2 0.2\nf -3 -2 -1\nl 1 2\np 3\n",
        );
        let m = Mesh::load(&p).unwrap();
        assert_eq!(m.triangles.len(), 3, "quad → 2 triangles, the line and point are ignored");
        assert_eq!(m.positions.len(), 7);
        assert_eq!(m.colors[0], [1.0, 0.0, 0.0]);
        // The second model's triangle refers to its own vertices after merging.
        assert_eq!(m.positions[m.triangles[2][0] as usize], [0.0, 0.0, 1.0]);
        assert_eq!(m.bounds(), ([0.0; 3], [1.0; 3]));
    }

    #[test]
    fn obj_material_diffuse_then_grey() {
        let d = Dir::new("mtl");
        d.write("m.mtl", b"newmtl red\nKd 0.8 0.1 0.1\n");
        let p = d.write("b.obj", b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n");
        assert_eq!(Mesh::load(&p).unwrap().colors, vec![[0.8, 0.1, 0.1]; 3]);
        let p = d.write("c.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        assert_eq!(Mesh::load(&p).unwrap().colors, vec![DEFAULT_GREY; 3]);
        d.write("bad.mtl", b"newmtl red\nKd 0.8\n");
        let p = d.write("d.obj", b"mtllib bad.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n");
        let e = err(&p);
        assert!(e.contains("bad.mtl") && e.contains("line 2") && e.contains("Kd"), "{e}");
    }

    #[test]
    fn obj_errors_name_the_line() {
        let d = Dir::new("objbad");
        let cases: [(&str, &[u8], &str); 7] = [
            ("nan.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "line 2 (vertex 2): position"),
            ("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n", "line 5 (face 2): vertex index \"9\" is out of range"),
            ("garbage.obj", b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", "line 2 (vertex 2)"),
            ("empty.obj", b"# nothing\n", "no faces"),
            ("lines.obj", b"v 0 0 0\nv 1 0 0\nl 1 2\n", "no faces"),
            ("face.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 3\n", "line 4 (face 1)"),
            ("mixed.obj", b"v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 3 (vertex 3): has no colour but vertex 1 has one"),
        ];
        for (name, text, want) in cases {
            let e = err(&d.write(name, text));
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        }
        assert!(err(&d.join("missing.obj")).contains("cannot read the mesh: No such file"));
        assert!(err(&d.write("x.stl", b"solid")).contains("expected a .obj or .ply"));
    }

    const PLY_HEADER: &str = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

    #[test]
    fn ply_ascii_with_colours_and_polygons() {
        let d = Dir::new("ply");
        let p = d.write("a.ply", format!("{PLY_HEADER}0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n4 0 1 2 3\n").as_bytes());
        let m = Mesh::load(&p).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.colors[0], [1.0, 0.0, 0.0]);
        assert!((m.colors[3][0] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn ply_binary_float_colours_and_extra_elements() {
        let d = Dir::new("plybin");
        let mut bytes = b"ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\n\
            property float red\nproperty float green\nproperty float blue\nproperty float confidence\nelement edge 1\nproperty int a\nproperty int b\n\
            element face 1\nproperty list uchar uint vertex_index\nend_header\n"
            .to_vec();
        for (p, c) in [([0.0f64, 0.0, 0.0], 0.25f32), ([1.0, 0.0, 0.0], 0.5), ([0.0, 1.0, 2.0], 1.0)] {
            for v in p {
                bytes.extend(v.to_le_bytes());
            }
            for v in [c, c, c, 9.0] {
                bytes.extend(v.to_le_bytes());
            }
        }
        bytes.extend(0i32.to_le_bytes());
        bytes.extend(1i32.to_le_bytes());
        bytes.push(3);
        for i in [0u32, 1, 2] {
            bytes.extend(i.to_le_bytes());
        }
        let p = d.write("b.ply", &bytes);
        let m = Mesh::load(&p).unwrap();
        assert_eq!(m.positions[2], [0.0, 1.0, 2.0]);
        assert_eq!(m.colors[1], [0.5; 3]);
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        // A NaN coordinate in binary data names the vertex.
        let mut nan = bytes.clone();
        let at = nan.len() - 13 - 8 - 3 * 40 + 40; // vertex 1's x (records: vertex 40 B, edge 8 B, face 13 B)
        nan[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        let e = err(&d.write("nan.ply", &nan));
        assert!(e.contains("nan.ply") && e.contains("vertex 1: position"), "{e}");
        // Truncated binary data is an error naming the element.
        let e = err(&d.write("t.ply", &bytes[..bytes.len() - 3]));
        assert!(e.contains("t.ply") && e.contains("element `face`"), "{e}");
    }

    #[test]
    fn ply_errors_name_vertex_and_face() {
        let d = Dir::new("plybad");
        let body = |v: &str, f: &str| format!("{PLY_HEADER}{v}1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n{f}\n");
        let cases = [
            ("nan.ply", body("0 nan 0 255 0 0\n", "3 0 1 2"), "element `vertex`: malformed or truncated data: Line 13"),
            ("index.ply", body("0 0 0 255 0 0\n", "3 0 1 7"), "face 0: vertex index 7 is out of range"),
            ("short.ply", body("0 0 0 255 0 0\n", ""), "element `face`"),
            ("header.ply", "ply\nformat ascii 1.0\nelement vertex x\nend_header\n".to_string(), "PLY header"),
            ("points.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n".to_string(), "no `face` element"),
        ];
        for (name, text, want) in cases {
            let e = err(&d.write(name, text.as_bytes()));
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        }
        let e = err(&d.write("float.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty float red\nproperty float green\nproperty float blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 2 0 0\n1 0 0 0 0 0\n0 1 0 0 0 0\n3 0 1 2\n"));
        assert!(e.contains("vertex 0: colour `red`"), "{e}");
    }

    #[test]
    fn mutated_files_never_panic() {
        use rand::{Rng, SeedableRng};
        let d = Dir::new("fuzz");
        d.write("m.mtl", b"newmtl a\nKd 0.1 0.2 0.3\nKa 1 1 1\n");
        let obj = b"mtllib m.mtl\no a\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nvt 0 0\nvn 0 0 1\nusemtl a\nf 1/1/1 2/1/1 3/1/1 4/1/1\ng b\nf -1 -2 -3\n".to_vec();
        let ply = format!("{PLY_HEADER}0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n4 0 1 2 3\n").into_bytes();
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
        assert_eq!(Mesh::load(&p).unwrap(), m);
        let mut twice = m.clone();
        twice.append(&m).unwrap();
        assert_eq!(twice.triangles[3], [5, 4, 3]);
        assert!(Mesh { triangles: vec![[0, 1, 3]], ..m.clone() }.validate().unwrap_err().contains("triangle 0"));
        assert!(Mesh { triangles: vec![], ..m }.validate().unwrap_err().contains("no triangles"));
    }
}
