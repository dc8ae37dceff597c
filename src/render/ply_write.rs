//! Writing PLY (binary little-endian) through `ply-rs-bw`'s writer, atomically: meshes
//! ([`Mesh::write_ply`]) and point clouds ([`write_point_cloud_ply`]).
//!
//! * mesh: element `vertex` with `float x, y, z` and `uchar red, green, blue`, element
//!   `face` with `list uchar int vertex_indices` — what [`Mesh::load`], MeshLab, Open3D
//!   and Blender read;
//! * point cloud: element `vertex` with `float x, y, z`, `float nx, ny, nz` when normals
//!   are given, then `uchar red, green, blue`; no faces.
//!
//! Colours in [0, 1] are stored as `round(255·c)` (clamped), so a colour k/255 reads
//! back exactly. Elements are streamed one at a time (the writer's `Ply` payload would
//! hold a map per vertex); the header and each element's bytes are ply-rs-bw's.

use super::Mesh;
use crate::error::{Error, Result};
use ply_rs_bw::ply::{Addable, ElementDef, Encoding, Header, PropertyAccess, PropertyDef, PropertyType, ScalarType};
use ply_rs_bw::writer::Writer;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// One vertex as the writer asks for it, property by property.
struct OutVertex {
    position: [f32; 3],
    normal: [f32; 3],
    color: [u8; 3],
}

impl PropertyAccess for OutVertex {
    fn new() -> Self {
        OutVertex { position: [0.0; 3], normal: [0.0; 3], color: [0; 3] }
    }

    fn get_float(&self, name: &str) -> Option<f32> {
        Some(match name {
            "x" => self.position[0],
            "y" => self.position[1],
            "z" => self.position[2],
            "nx" => self.normal[0],
            "ny" => self.normal[1],
            "nz" => self.normal[2],
            _ => return None,
        })
    }

    fn get_uchar(&self, name: &str) -> Option<u8> {
        Some(match name {
            "red" => self.color[0],
            "green" => self.color[1],
            "blue" => self.color[2],
            _ => return None,
        })
    }
}

/// One triangle as the writer asks for it.
struct OutFace([i32; 3]);

impl PropertyAccess for OutFace {
    fn new() -> Self {
        OutFace([0; 3])
    }

    fn get_list_int(&self, name: &str) -> Option<&[i32]> {
        (name == "vertex_indices").then_some(&self.0[..])
    }
}

/// A colour in [0, 1] as a byte (clamped; NaN as 0).
fn color_byte(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn element(name: &str, count: usize, properties: &[(&str, PropertyType)]) -> ElementDef {
    let mut e = ElementDef::new(name.to_string());
    e.count = count;
    for (p, t) in properties {
        e.properties.add(PropertyDef::new(p.to_string(), t.clone()));
    }
    e
}

/// The `vertex` element: x y z, nx ny nz when `normals`, red green blue.
fn vertex_element(count: usize, normals: bool) -> ElementDef {
    let float = || PropertyType::Scalar(ScalarType::Float);
    let uchar = || PropertyType::Scalar(ScalarType::UChar);
    let mut props = vec![("x", float()), ("y", float()), ("z", float())];
    if normals {
        props.extend([("nx", float()), ("ny", float()), ("nz", float())]);
    }
    props.extend([("red", uchar()), ("green", uchar()), ("blue", uchar())]);
    element("vertex", count, &props)
}

fn header(elements: Vec<ElementDef>, comment: String) -> Header {
    let mut h = Header::new();
    h.encoding = Encoding::BinaryLittleEndian;
    h.comments.push(comment);
    for e in elements {
        h.elements.add(e);
    }
    h
}

/// Streams the header and the vertices (and the faces, if any) into `w`.
fn write_body(w: &mut dyn Write, header: &Header, positions: &[[f32; 3]], colors: &[[f32; 3]], normals: Option<&[[f32; 3]]>, triangles: &[[u32; 3]]) -> std::io::Result<()> {
    let mut w = w;
    let vertices = Writer::<OutVertex>::new();
    vertices.write_header(&mut w, header)?;
    let vdef = &header.elements["vertex"];
    for (i, (p, c)) in positions.iter().zip(colors).enumerate() {
        let v = OutVertex { position: *p, normal: normals.map(|n| n[i]).unwrap_or_default(), color: c.map(color_byte) };
        vertices.write_little_endian_element(&mut w, &v, vdef)?;
    }
    if let Some(fdef) = header.elements.get("face") {
        let faces = Writer::<OutFace>::new();
        for t in triangles {
            // Indices were checked to fit an int before the header was written.
            faces.write_little_endian_element(&mut w, &OutFace(t.map(|i| i as i32)), fdef)?;
        }
    }
    w.flush()
}

/// The header of a mesh of `vertices` and `triangles`.
fn mesh_header(vertices: usize, triangles: usize) -> Header {
    header(
        vec![vertex_element(vertices, false), face_element(triangles)],
        format!("mvrefine mesh: {vertices} vertices, {triangles} triangles"),
    )
}

fn face_element(count: usize) -> ElementDef {
    element("face", count, &[("vertex_indices", PropertyType::List(ScalarType::UChar, ScalarType::Int))])
}

/// The error of a mesh of `vertices` that PLY's `int` indices cannot number, if so.
fn check_index_range(path: &Path, vertices: usize) -> Result<()> {
    if i32::try_from(vertices).is_err() {
        return Err(Error::file(path, format!("not written: {vertices} vertices exceed the 2^31 − 1 that PLY int indices reach")));
    }
    Ok(())
}

impl Mesh {
    /// Writes the mesh as binary little-endian PLY, atomically: `float x y z`,
    /// `uchar red green blue` per vertex, `list uchar int vertex_indices` per triangle.
    /// The mesh is checked first ([`Mesh::validate`]); PLY's `int` indices limit it to
    /// 2^31 − 1 vertices.
    pub fn write_ply(&self, path: &Path) -> Result<()> {
        self.validate().map_err(|m| Error::file(path, format!("not written: {m}")))?;
        check_index_range(path, self.positions.len())?;
        let h = mesh_header(self.positions.len(), self.triangles.len());
        crate::files::write_atomically_with(path, |w| write_body(w, &h, &self.positions, &self.colors, None, &self.triangles))
    }
}

/// A temporary file that one element's records are appended to, removed when dropped.
struct Spool {
    path: PathBuf,
    writer: BufWriter<std::fs::File>,
}

impl Spool {
    fn create(path: PathBuf) -> Result<Spool> {
        let file = std::fs::File::create(&path).map_err(|e| crate::files::write_error(&path, "cannot write", &e))?;
        Ok(Spool { writer: BufWriter::with_capacity(1 << 20, file), path })
    }
}

impl Drop for Spool {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// A mesh or a point cloud written as it is made, in the format of [`Mesh::write_ply`]
/// or [`write_point_cloud_ply`] (with normals): vertices (and triangles) are appended to
/// temporary files beside the target, so the host holds none of them, and
/// [`finish`](Self::finish) writes the header, which needs their counts, then the
/// files' bytes into the target, atomically. Dropped unfinished, it removes its
/// temporary files and leaves the target as it was. Values are checked as they come: a
/// triangle's vertices must have been given before it, positions and normals finite.
pub struct PlyStream {
    path: PathBuf,
    vertices: Spool,
    /// None: a point cloud.
    faces: Option<Spool>,
    vertex_count: usize,
    triangle_count: usize,
    /// The elements' properties (the counts are filled in at the end).
    header: Header,
}

impl PlyStream {
    /// A mesh into `path` (which is written only at [`finish`](Self::finish)).
    pub fn mesh(path: &Path) -> Result<PlyStream> {
        PlyStream::create(path, Some(Spool::create(crate::files::temporary_beside(path, "faces"))?))
    }

    /// A point cloud with normals into `path` ([`point`](Self::point)).
    pub fn point_cloud(path: &Path) -> Result<PlyStream> {
        PlyStream::create(path, None)
    }

    fn create(path: &Path, faces: Option<Spool>) -> Result<PlyStream> {
        let vertices = Spool::create(crate::files::temporary_beside(path, "vertices"))?;
        let mut stream = PlyStream { path: path.to_path_buf(), vertices, faces, vertex_count: 0, triangle_count: 0, header: Header::new() };
        stream.header = stream.header_now();
        Ok(stream)
    }

    /// The header of what was given so far.
    fn header_now(&self) -> Header {
        match self.faces {
            Some(_) => mesh_header(self.vertex_count, self.triangle_count),
            None => header(vec![vertex_element(self.vertex_count, true)], format!("mvrefine point cloud: {} points", self.vertex_count)),
        }
    }

    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    pub fn triangle_count(&self) -> usize {
        self.triangle_count
    }

    fn io_error(&self, e: &std::io::Error) -> Error {
        crate::files::write_error(&self.path, "cannot write", e)
    }

    fn write_vertex(&mut self, position: [f32; 3], normal: [f32; 3], color: [f32; 3]) -> Result<u32> {
        check_index_range(&self.path, self.vertex_count + 1)?;
        for (what, v) in [("position", position), ("normal", normal)] {
            if !v.iter().all(|x| x.is_finite()) {
                return Err(Error::file(&self.path, format!("not written: point {}: {what} {v:?} is not finite", self.vertex_count)));
            }
        }
        let v = OutVertex { position, normal, color: color.map(color_byte) };
        let written = Writer::<OutVertex>::new().write_little_endian_element(&mut self.vertices.writer, &v, &self.header.elements["vertex"]);
        written.map_err(|e| self.io_error(&e))?;
        self.vertex_count += 1;
        Ok(self.vertex_count as u32 - 1)
    }

    /// Appends a point of a point cloud: position, unit normal, colour in [0, 1].
    pub fn point(&mut self, position: [f32; 3], normal: [f32; 3], color: [f32; 3]) -> Result<()> {
        if self.faces.is_some() {
            return Err(Error::file(&self.path, "not written: a point given to a mesh (its vertices have no normals)"));
        }
        self.write_vertex(position, normal, color).map(|_| ())
    }

    /// Writes the header and the spooled vertices (and triangles) into the target
    /// (atomically), and removes the temporary files.
    pub fn finish(mut self) -> Result<()> {
        let mut flushed = self.vertices.writer.flush();
        if let Some(f) = &mut self.faces {
            flushed = flushed.and_then(|()| f.writer.flush());
        }
        flushed.map_err(|e| self.io_error(&e))?;
        let h = self.header_now();
        let spools: Vec<&PathBuf> = std::iter::once(&self.vertices.path).chain(self.faces.as_ref().map(|f| &f.path)).collect();
        crate::files::write_atomically_with(&self.path, |w| {
            Writer::<OutVertex>::new().write_header(w, &h)?;
            for spool in spools {
                std::io::copy(&mut std::fs::File::open(spool)?, w)?;
            }
            w.flush()
        })
    }
}

impl crate::refine::tsdf::marching_tetrahedra::MeshSink for PlyStream {
    fn vertex(&mut self, position: [f32; 3], color: [f32; 3]) -> Result<u32> {
        if self.faces.is_none() {
            return Err(Error::file(&self.path, "not written: a mesh vertex given to a point cloud"));
        }
        self.write_vertex(position, [0.0; 3], color)
    }

    fn triangle(&mut self, t: [u32; 3]) -> Result<()> {
        if let Some(i) = t.iter().find(|&&i| i as usize >= self.vertex_count) {
            return Err(Error::file(&self.path, format!("not written: triangle {} names vertex {i} of {} given", self.triangle_count, self.vertex_count)));
        }
        let (faces, def) = match &mut self.faces {
            Some(f) => (&mut f.writer, &self.header.elements["face"]),
            None => return Err(Error::file(&self.path, "not written: a triangle given to a point cloud")),
        };
        let written = Writer::<OutFace>::new().write_little_endian_element(faces, &OutFace(t.map(|i| i as i32)), def);
        written.map_err(|e| crate::files::write_error(&self.path, "cannot write", &e))?;
        self.triangle_count += 1;
        Ok(())
    }
}

/// Writes a point cloud as binary little-endian PLY, atomically: per point `float x y z`,
/// `float nx ny nz` when `normals` is given, and `uchar red green blue` (colours in
/// [0, 1]). `colors` and `normals` must have one entry per position; positions and
/// normals must be finite.
pub fn write_point_cloud_ply(path: &Path, positions: &[[f32; 3]], colors: &[[f32; 3]], normals: Option<&[[f32; 3]]>) -> Result<()> {
    let fail = |m: String| Error::file(path, format!("not written: {m}"));
    if colors.len() != positions.len() {
        return Err(fail(format!("{} colours for {} points; expected one colour per point", colors.len(), positions.len())));
    }
    if let Some(n) = normals.filter(|n| n.len() != positions.len()) {
        return Err(fail(format!("{} normals for {} points; expected one normal per point", n.len(), positions.len())));
    }
    let finite = |v: &[f32; 3]| v.iter().all(|c| c.is_finite());
    if let Some(i) = positions.iter().position(|p| !finite(p)) {
        return Err(fail(format!("point {i}: position {:?} is not finite", positions[i])));
    }
    if let Some(i) = normals.and_then(|n| n.iter().position(|v| !finite(v))) {
        return Err(fail(format!("point {i}: normal {:?} is not finite", normals.unwrap()[i])));
    }
    let h = header(vec![vertex_element(positions.len(), normals.is_some())], format!("mvrefine point cloud: {} points", positions.len()));
    crate::files::write_atomically_with(path, |w| write_body(w, &h, positions, colors, normals, &[]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::ScratchDir;
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::DefaultElement;

    /// A colour that survives the byte round trip exactly.
    fn byte_color(k: usize) -> [f32; 3] {
        [(k * 37 % 256) as f32 / 255.0, (k * 91 % 256) as f32 / 255.0, (k * 13 % 256) as f32 / 255.0]
    }

    #[test]
    fn mesh_round_trips_through_load() {
        let d = ScratchDir::new("plywrite").unwrap();
        let positions: Vec<[f32; 3]> = (0..7).map(|i| [i as f32 * 0.25 - 1.0, (i * i) as f32 * 1e-3, -3.5e4 + i as f32]).collect();
        let mesh = Mesh {
            colors: (0..positions.len()).map(byte_color).collect(),
            positions,
            triangles: vec![[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 0, 3]],
        };
        let path = d.path().join("m.ply");
        mesh.write_ply(&path).unwrap();
        let back = Mesh::load(&path).unwrap();
        assert_eq!(back, mesh);
        let text = std::fs::read(&path).unwrap();
        let head = String::from_utf8_lossy(&text[..text.windows(10).position(|w| w == b"end_header").unwrap()]).into_owned();
        assert!(head.contains("format binary_little_endian 1.0") && head.contains("property list uchar int vertex_indices"), "{head}");
        // Only the file itself: no temporary left beside it.
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn invalid_mesh_is_not_written() {
        let d = ScratchDir::new("plywrite-bad").unwrap();
        let path = d.path().join("bad.ply");
        let mesh = Mesh { positions: vec![[0.0; 3]; 3], colors: vec![[0.5; 3]; 3], triangles: vec![[0, 1, 3]] };
        let e = mesh.write_ply(&path).unwrap_err().to_string();
        assert!(e.contains("bad.ply") && e.contains("triangle 0"), "{e}");
        assert!(!path.exists());
    }

    /// Reads a point cloud back with ply-rs-bw's own parser.
    fn read_cloud(path: &Path) -> (Header, Vec<DefaultElement>) {
        let mut file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
        let ply = Parser::<DefaultElement>::new().read_ply(&mut file).unwrap();
        let vertices = ply.payload["vertex"].clone();
        (ply.header, vertices)
    }

    fn float(e: &DefaultElement, k: &str) -> f32 {
        match e[k] {
            ply_rs_bw::ply::Property::Float(v) => v,
            ref p => panic!("{k}: {p:?}"),
        }
    }

    fn uchar(e: &DefaultElement, k: &str) -> u8 {
        match e[k] {
            ply_rs_bw::ply::Property::UChar(v) => v,
            ref p => panic!("{k}: {p:?}"),
        }
    }

    #[test]
    fn point_cloud_reads_back_with_ply_rs() {
        let d = ScratchDir::new("plycloud").unwrap();
        let n = 50;
        let positions: Vec<[f32; 3]> = (0..n).map(|i| [i as f32 * 0.1, -(i as f32), 1.0 / (1.0 + i as f32)]).collect();
        let normals: Vec<[f32; 3]> = (0..n).map(|i| [(i as f32).cos(), (i as f32).sin(), 0.0]).collect();
        let colors: Vec<[f32; 3]> = (0..n).map(byte_color).collect();
        for with_normals in [true, false] {
            let path = d.path().join(format!("c{with_normals}.ply"));
            write_point_cloud_ply(&path, &positions, &colors, with_normals.then_some(&normals[..])).unwrap();
            let (header, vertices) = read_cloud(&path);
            assert_eq!(header.encoding, Encoding::BinaryLittleEndian);
            assert_eq!(header.elements.len(), 1, "a point cloud has no faces");
            let names: Vec<&str> = header.elements["vertex"].properties.keys().map(String::as_str).collect();
            let want: &[&str] = if with_normals { &["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"] } else { &["x", "y", "z", "red", "green", "blue"] };
            assert_eq!(names, want);
            assert_eq!(vertices.len(), n);
            for (i, v) in vertices.iter().enumerate() {
                assert_eq!([float(v, "x"), float(v, "y"), float(v, "z")], positions[i]);
                if with_normals {
                    assert_eq!([float(v, "nx"), float(v, "ny"), float(v, "nz")], normals[i]);
                }
                assert_eq!([uchar(v, "red"), uchar(v, "green"), uchar(v, "blue")].map(|c| c as f32 / 255.0), colors[i]);
            }
        }
    }

    #[test]
    fn point_cloud_checks_its_inputs() {
        let d = ScratchDir::new("plycloud-bad").unwrap();
        let path = d.path().join("c.ply");
        let p = vec![[0.0f32; 3]; 2];
        let e = write_point_cloud_ply(&path, &p, &[[0.0; 3]], None).unwrap_err().to_string();
        assert!(e.contains("c.ply") && e.contains("1 colours for 2 points"), "{e}");
        let e = write_point_cloud_ply(&path, &p, &[[0.0; 3]; 2], Some(&[[0.0; 3]])).unwrap_err().to_string();
        assert!(e.contains("1 normals for 2 points"), "{e}");
        let e = write_point_cloud_ply(&path, &[[0.0, f32::NAN, 0.0], [0.0; 3]], &[[0.0; 3]; 2], None).unwrap_err().to_string();
        assert!(e.contains("point 0: position"), "{e}");
        assert!(!path.exists());
    }
}
