//! PLY through `ply-rs-bw` (ASCII, binary of either byte order; any scalar types, list
//! counts and items of any integer type): element `vertex` with `x`, `y`, `z` and
//! optional `red`, `green`, `blue`; element `face` with a list `vertex_indices` (or
//! `vertex_index`), polygons; element `tristrips` with the same list, strips of
//! triangles (-1 ends one). Other elements and properties are skipped. What is
//! skipped or used: the module docs of [`super`].

use super::{Mesh, Triangles, DEFAULT_GREY};
use crate::error::{shorten, Error, Result};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{ElementDef, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType};
use std::io::BufReader;
use std::path::Path;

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
        if !INDEX_NAMES.contains(&name) {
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

/// The names of the list of a face's (or strip's) vertex indices.
const INDEX_NAMES: [&str; 2] = ["vertex_indices", "vertex_index"];

/// A strip's restart, -1 in the file.
const RESTART: u32 = u32::MAX;

impl PlyFace {
    /// The vertex indices of item `index` of `element` (face or tristrips; in a strip -1
    /// becomes [`RESTART`]) into `out`, each checked against the `n` vertices.
    fn indices_into(&self, element: &str, index: usize, n: usize, out: &mut Vec<u32>) -> std::result::Result<(), String> {
        let what = || format!("{element} {index}");
        let strip = element == "tristrips";
        if !self.seen {
            return Err(format!("{}: expected a list property `vertex_indices` (or `vertex_index`)", what()));
        }
        out.clear();
        for &i in &self.indices {
            out.push(match i {
                -1 if strip => RESTART,
                0.. if (i as u64) < n as u64 => i as u32,
                _ => return Err(format!("{}: vertex index {i} is out of range: expected 0..{n}{}", what(), if strip { " (or -1 between strips)" } else { "" })),
            });
        }
        Ok(())
    }
}

/// Skips elements other than vertices, faces and strips.
struct PlySkip;

impl PropertyAccess for PlySkip {
    fn new() -> Self {
        PlySkip
    }
}

/// Checks from the header that the vertex indices of faces or strips, if the element
/// has them, are a list of integers counted by an integer (ply-rs-bw would read floats
/// and refuse them only with the element's line).
fn check_index_list(element: &ElementDef) -> std::result::Result<(), String> {
    let integer = |t: &ScalarType| !matches!(t, ScalarType::Float | ScalarType::Double);
    for p in element.properties.values().filter(|p| INDEX_NAMES.contains(&p.name.as_str())) {
        match &p.data_type {
            PropertyType::List(count, item) if integer(count) && integer(item) => {}
            other => {
                // ScalarType's names, lowercased, are PLY's.
                let ty = |t: &ScalarType| format!("{t:?}").to_lowercase();
                let declared = match other {
                    PropertyType::List(count, item) => format!("list {} {}", ty(count), ty(item)),
                    PropertyType::Scalar(t) => ty(t),
                };
                return Err(format!(
                    "property `{}` is `{declared}`; expected a list of integers counted by an integer (char, uchar, short, ushort, int or uint)",
                    p.name
                ));
            }
        }
    }
    Ok(())
}

/// Loads a PLY file: its mesh, not yet validated, and its warnings.
pub(super) fn load(path: &Path) -> Result<(Mesh, Vec<String>)> {
    let fail = |m: String| Error::file(path, m);
    // The first line of a PLY parser error (the rest repeats the input and the grammar), cut.
    let first_line = |e: ply_rs_bw::parser::ParseError| shorten(e.to_string().lines().next().unwrap_or_default());
    let file = crate::files::open(path, "mesh")?;
    let mut reader = Reader::new(BufReader::with_capacity(1 << 20, file));
    let header = Parser::<PlySkip>::new().read_header(&mut reader).map_err(|e| fail(format!("not a valid PLY header: {}", first_line(e))))?;
    let mut vertices: Option<Vec<PlyVertex>> = None;
    let (mut faces, mut strips): (Option<Vec<PlyFace>>, Option<Vec<PlyFace>>) = (None, None);
    let mut ignored = Vec::new();
    for (name, element) in &header.elements {
        if name == "face" || name == "tristrips" {
            check_index_list(element).map_err(|m| fail(format!("element `{name}`: {m}")))?;
        }
        let context = |e: ply_rs_bw::parser::ParseError| fail(format!("element `{}`: malformed or truncated data: {}", shorten(name), first_line(e)));
        match name.as_str() {
            "vertex" => vertices = Some(Parser::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?),
            "face" => faces = Some(Parser::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?),
            "tristrips" => strips = Some(Parser::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?),
            _ => {
                Parser::<PlySkip>::new().read_payload_for_element(&mut reader, element, &header).map_err(context)?;
                if element.count > 0 {
                    ignored.push(format!("{} ({})", crate::files::excerpt(name), element.count));
                }
            }
        }
    }
    let vertices = vertices.ok_or_else(|| fail("no `vertex` element: expected a PLY mesh with vertices x, y, z".into()))?;
    if faces.is_none() && strips.is_none() {
        return Err(fail("no `face` or `tristrips` element: expected a triangle mesh, not a point cloud".into()));
    }
    super::index_u32(vertices.len()).map_err(|e| fail(e.to_string()))?;

    let has_color = vertices.first().is_some_and(|v| v.seen & 0b111000 == 0b111000);
    let mut triangles = Triangles::default();
    let mesh = &mut triangles.mesh;
    mesh.positions.reserve(vertices.len());
    mesh.colors.reserve(vertices.len());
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
    let n = vertices.len();
    let mut corners = Vec::new();
    for (f, face) in faces.iter().flatten().enumerate() {
        face.indices_into("face", f, n, &mut corners).map_err(fail)?;
        triangles.polygon(&corners);
    }
    for (s, strip) in strips.iter().flatten().enumerate() {
        strip.indices_into("tristrips", s, n, &mut corners).map_err(fail)?;
        // Each run between restarts is a strip; every other triangle is turned over so
        // that all keep the winding of the first.
        for run in corners.split(|&i| i == RESTART) {
            for k in 2..run.len() {
                let (a, b, c) = (run[k - 2], run[k - 1], run[k]);
                triangles.strip_triangle(if k % 2 == 0 { [a, b, c] } else { [b, a, c] });
            }
        }
    }
    let mut warnings = Vec::new();
    if !ignored.is_empty() {
        warnings.push(format!("ignored elements other than vertex, face and tristrips: {}", ignored.join(", ")));
    }
    triangles.finish(path, warnings)
}

#[cfg(test)]
mod tests {
    use super::super::testing::{err, loaded, Dir, PLY_HEADER};

    /// Vertices of a unit square (0–3, 2 and 3 swapped: 0 1 2 3 is a strip), then (2, 0, 0).
    const SQUARE: [[f32; 3]; 5] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 0.0]];

    fn ascii(vertices: &[[f32; 3]], elements: &str, body: &str) -> Vec<u8> {
        let mut s = format!("ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n{elements}end_header\n", vertices.len());
        for v in vertices {
            s += &format!("{} {} {}\n", v[0], v[1], v[2]);
        }
        (s + body).into_bytes()
    }

    #[test]
    fn ascii_with_colours_and_polygons() {
        let d = Dir::new("ply");
        let (m, warnings) = loaded(&d, "a.ply", format!("{PLY_HEADER}0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n4 0 1 2 3\n").as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.colors[0], [1.0, 0.0, 0.0]);
        assert!((m.colors[3][0] - 0.2).abs() < 1e-6);
        assert!(warnings.is_empty(), "{warnings:?}");
    }

    #[test]
    fn binary_float_colours_and_extra_elements() {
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
        let (m, warnings) = loaded(&d, "b.ply", &bytes);
        assert_eq!(m.positions[2], [0.0, 1.0, 2.0]);
        assert_eq!(m.colors[1], [0.5; 3]);
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert_eq!(warnings, ["ignored elements other than vertex, face and tristrips: \"edge\" (1)"]);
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

    /// `v` as the integer type `ty` of a PLY file, in either byte order.
    fn integer(ty: &str, v: i64, big_endian: bool) -> Vec<u8> {
        let mut b = match ty {
            "char" | "int8" => (v as i8).to_le_bytes().to_vec(),
            "uchar" | "uint8" => (v as u8).to_le_bytes().to_vec(),
            "short" | "int16" => (v as i16).to_le_bytes().to_vec(),
            "ushort" | "uint16" => (v as u16).to_le_bytes().to_vec(),
            "int" | "int32" => (v as i32).to_le_bytes().to_vec(),
            _ => (v as u32).to_le_bytes().to_vec(),
        };
        if big_endian {
            b.reverse();
        }
        b
    }

    #[test]
    fn face_lists_of_every_integer_type_in_both_byte_orders() {
        let d = Dir::new("plytypes");
        let types = ["char", "uchar", "short", "ushort", "int", "uint", "int8", "uint8", "int16", "uint16", "int32", "uint32"];
        for big_endian in [false, true] {
            for count in types {
                for item in types {
                    let order = if big_endian { "big" } else { "little" };
                    let mut bytes = format!(
                        "ply\nformat binary_{order}_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty float confidence\n\
                         element face 1\nproperty uchar flags\nproperty list {count} {item} vertex_indices\nproperty float quality\nend_header\n"
                    )
                    .into_bytes();
                    for v in &SQUARE[..4] {
                        for c in [v[0], v[1], v[2], 0.5] {
                            bytes.extend(if big_endian { c.to_be_bytes() } else { c.to_le_bytes() });
                        }
                    }
                    bytes.push(7);
                    bytes.extend(integer(count, 4, big_endian));
                    for i in [0, 1, 3, 2] {
                        bytes.extend(integer(item, i, big_endian));
                    }
                    bytes.extend([0; 4]);
                    let (m, warnings) = loaded(&d, "t.ply", &bytes);
                    assert_eq!((m.positions.len(), &m.triangles[..]), (4, &[[0, 1, 3], [0, 3, 2]][..]), "{order} endian, list {count} {item}");
                    assert!(warnings.is_empty(), "{warnings:?}");
                }
            }
        }
    }

    #[test]
    fn tristrips_alternate_and_restart() {
        let d = Dir::new("strips");
        let elements = "element tristrips 2\nproperty list int int vertex_indices\n";
        // 0 1 2 3: two triangles, the second turned over; -1 restarts: 1 4 3. Then a
        // strip that starts with a repeated vertex (how strips are joined: the degenerate
        // triangle says nothing) and ends with a collinear triangle (0 1 4).
        let (m, warnings) = loaded(&d, "s.ply", &ascii(&SQUARE, elements, "8 0 1 2 3 -1 1 4 3\n5 2 2 0 1 4\n"));
        assert_eq!(m.triangles, vec![[0, 1, 2], [2, 1, 3], [1, 4, 3], [0, 2, 1]]);
        let normal = |t: [u32; 3]| {
            let [a, b, c] = t.map(|i| SQUARE[i as usize]);
            (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        };
        assert!(normal(m.triangles[0]) > 0.0 && normal(m.triangles[1]) > 0.0, "one strip, one winding");
        assert_eq!(warnings, ["skipped 1 zero-area triangle"]);
        // Faces and strips together; a strip index past the vertices is an error.
        let both = format!("element face 1\nproperty list uchar int vertex_indices\n{elements}");
        let (m, _) = loaded(&d, "both.ply", &ascii(&SQUARE, &both, "3 0 1 2\n3 1 3 2\n0\n"));
        assert_eq!(m.triangles, vec![[0, 1, 2], [1, 3, 2]]);
        let e = err(&d.write("far.ply", &ascii(&SQUARE, elements, "3 0 1 9\n3 -1 -1 -1\n")));
        assert!(e.contains("far.ply") && e.contains("tristrips 0: vertex index 9 is out of range: expected 0..5 (or -1 between strips)"), "{e}");
    }

    #[test]
    fn untidy_faces_are_skipped_as_in_obj() {
        let d = Dir::new("plyuntidy");
        let elements = "element face 6\nproperty list uchar uint vertex_indices\nelement material 0\nproperty float shine\n";
        let body = "2 0 1\n0\n3 0 1 1\n4 0 1 1 2\n3 0 1 4\n3 1 3 2\n";
        let (m, warnings) = loaded(&d, "u.ply", &ascii(&SQUARE, elements, body));
        assert_eq!(m.triangles, vec![[0, 1, 2], [1, 3, 2]]);
        assert_eq!(
            warnings,
            [
                "skipped 2 faces of fewer than 3 vertices",
                "skipped 1 face that repeats a vertex (fewer than 3 distinct vertices)",
                "kept 1 face that repeats a vertex, without the repeats",
                "skipped 1 zero-area triangle",
            ]
        );
        let e = err(&d.write("flat.ply", &ascii(&SQUARE, "element face 2\nproperty list uchar int vertex_indices\n", "3 0 1 4\n2 0 1\n")));
        assert!(e.contains("flat.ply") && e.contains("no usable triangles: 0 of 2 faces had 3 distinct vertices and non-zero area"), "{e}");
    }

    #[test]
    fn errors_name_vertex_and_face() {
        let d = Dir::new("plybad");
        let body = |v: &str, f: &str| format!("{PLY_HEADER}{v}1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n{f}\n");
        let cases = [
            ("nan.ply", body("0 nan 0 255 0 0\n", "3 0 1 2"), "element `vertex`: malformed or truncated data: Line 13"),
            ("index.ply", body("0 0 0 255 0 0\n", "3 0 1 7"), "face 0: vertex index 7 is out of range"),
            ("negative.ply", body("0 0 0 255 0 0\n", "3 0 1 -1"), "face 0: vertex index -1 is out of range: expected 0..4"),
            ("short.ply", body("0 0 0 255 0 0\n", ""), "element `face`"),
            ("header.ply", "ply\nformat ascii 1.0\nelement vertex x\nend_header\n".to_string(), "PLY header"),
            ("points.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n".to_string(), "no `face` or `tristrips` element"),
            ("floats.ply", String::from_utf8(ascii(&SQUARE, "element face 1\nproperty list uchar float vertex_indices\n", "3 0 1 2\n")).unwrap(), "element `face`: property `vertex_indices` is `list uchar float`; expected a list of integers"),
        ];
        for (name, text, want) in cases {
            let e = err(&d.write(name, text.as_bytes()));
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        }
        let e = err(&d.write("float.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty float red\nproperty float green\nproperty float blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 2 0 0\n1 0 0 0 0 0\n0 1 0 0 0 0\n3 0 1 2\n"));
        assert!(e.contains("vertex 0: colour `red`"), "{e}");
    }
}
