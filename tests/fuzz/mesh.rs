//! Mesh files: OBJ (and its material library) and PLY, ASCII and binary.

use super::mutate::{number_text, HOSTILE};
use super::{fuzz, outcome, put, Invariants, Outcome};
use std::path::Path;
use mvrefine::Mesh;
use proptest::prelude::*;

impl Invariants for Mesh {
    /// Triangles, one colour per vertex, finite positions, colours in [0, 1], indices in
    /// range; and, loaded, every triangle of three distinct vertices and non-zero area.
    fn check(&self) -> Result<(), String> {
        self.validate()?;
        for (k, t) in self.triangles.iter().enumerate() {
            let [a, b, c] = t.map(|i| self.positions[i as usize].map(f64::from));
            let (u, v) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
            let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || cross == [0.0; 3] {
                return Err(format!("triangle {k} {t:?} repeats a vertex or has zero area"));
            }
        }
        Ok(())
    }
}

pub const OBJ_SEED: &[u8] = b"mtllib m.mtl\no a\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nvt 0 0\nvt 1 0 0\nvn 0 0 1\n\
usemtl a\nf 1/1/1 2/2/1 3/1/1 4/1/1\ng b\nf -1 -2 -3\nf 1//1 2//1 3//1\nl 1 2\np 3\n";
const OBJ_GREY_SEED: &[u8] = b"mtllib m.mtl\nv 0 0 0\nv 1 0 0 1\nv 0 1 0\nv 1 1 1\nusemtl a\nf 1 2 3 4\ns off\nf 4 3 2\n";
pub const MTL_SEED: &[u8] = b"newmtl a\nKa 1 1 1\nKd 0.1 0.2 0.3\nKs 0 0 0\nNs 10\nd 1\nillum 2\nmap_Kd t.png\nnewmtl b\nKd 1 1 1\n";

fn index_token() -> impl Strategy<Value = String> {
    let index = prop_oneof![
        6 => (-12i64..12).prop_map(|i| i.to_string()),
        1 => prop::sample::select(HOSTILE).prop_map(|t| String::from_utf8_lossy(t).into_owned()),
        1 => any::<i64>().prop_map(|i| i.to_string()),
    ];
    (index, prop::sample::select(&["", "/1", "//1", "/1/1", "/", "/-1/", "/9/9"][..])).prop_map(|(i, s)| format!("{i}{s}"))
}

/// OBJ files of random vertices (3, 4 or 6 numbers, some hostile) and faces of 0 to 300
/// corners whose indices are in or out of range, negative (relative) or zero.
fn obj_structured() -> impl Strategy<Value = Vec<u8>> {
    let vertex = prop::sample::select(&[3usize, 3, 3, 6, 6, 4, 2, 7][..]).prop_flat_map(|n| prop::collection::vec(number_text(), n));
    let arity = prop_oneof![8 => 0usize..6, 1 => 0usize..300];
    let face = (prop::sample::select(&["f", "f", "f", "l", "p", "vt", "vn"][..]), arity.prop_flat_map(|n| prop::collection::vec(index_token(), n)));
    (prop::collection::vec(vertex, 0..12), prop::collection::vec(face, 0..8), any::<bool>()).prop_map(|(vs, fs, mtl)| {
        let mut s = String::from(if mtl { "mtllib m.mtl\nusemtl a\n" } else { "" });
        for v in vs {
            s += &format!("v {}\n", v.join(" "));
        }
        for (key, f) in fs {
            s += &format!("{key} {}\n", f.join(" "));
        }
        s.into_bytes()
    })
}

/// `mvrefine render-view --mesh f.obj` beside the seed material library.
pub fn parse_obj(dir: &Path, bytes: &[u8]) -> Outcome {
    put(dir, "m.mtl", MTL_SEED);
    outcome(Mesh::load(&put(dir, "f.obj", bytes)))
}

/// The material library `m.mtl` of an OBJ file.
pub fn parse_mtl(dir: &Path, bytes: &[u8]) -> Outcome {
    put(dir, "m.mtl", bytes);
    outcome(Mesh::load(&put(dir, "f.obj", OBJ_GREY_SEED)))
}

pub fn parse_ply(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(Mesh::load(&put(dir, "f.ply", bytes)))
}

#[test]
fn obj() {
    fuzz("obj", vec![OBJ_SEED.to_vec(), OBJ_GREY_SEED.to_vec()], Some(obj_structured().boxed()), parse_obj);
}

#[test]
fn mtl() {
    fuzz("mtl", vec![MTL_SEED.to_vec()], None, parse_mtl);
}

pub const PLY_ASCII_SEED: &[u8] = b"ply\nformat ascii 1.0\ncomment seed\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 51 51 51\n4 0 1 2 3\n3 3 2 1\n";

/// A binary PLY: double positions, float colours, an extra element, uint face lists.
pub fn ply_binary_seed(big_endian: bool) -> Vec<u8> {
    let order = if big_endian { "big" } else { "little" };
    let mut bytes = format!(
        "ply\nformat binary_{order}_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\n\
         property float red\nproperty float green\nproperty float blue\nelement edge 1\nproperty int a\nproperty int b\n\
         element face 1\nproperty list uchar uint vertex_index\nend_header\n"
    )
    .into_bytes();
    let put = |bytes: &mut Vec<u8>, le: [u8; 8], n: usize| {
        let mut b = le[..n].to_vec();
        if big_endian {
            b.reverse();
        }
        bytes.extend(b);
    };
    let widen = |b: [u8; 4]| [b[0], b[1], b[2], b[3], 0, 0, 0, 0];
    for (p, c) in [([0.0f64, 0.0, 0.0], 0.25f32), ([1.0, 0.0, 0.0], 0.5), ([0.0, 1.0, 2.0], 1.0)] {
        for v in p {
            put(&mut bytes, v.to_le_bytes(), 8);
        }
        for _ in 0..3 {
            put(&mut bytes, widen(c.to_le_bytes()), 4);
        }
    }
    for v in [0i32, 1] {
        put(&mut bytes, widen(v.to_le_bytes()), 4);
    }
    bytes.push(3);
    for i in [0u32, 1, 2] {
        put(&mut bytes, widen(i.to_le_bytes()), 4);
    }
    bytes
}

const PLY_TYPES: &[&str] = &["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8", "int32", "float32", "float64", "half", "list uchar int", ""];
const PLY_COUNTS: &[&str] = &["0", "1", "3", "4", "100", "65536", "2147483647", "2147483648", "4294967295", "4294967296", "9223372036854775807", "18446744073709551615", "99999999999999999999", "-1", "x"];

fn ply_element(name: &'static str, properties: Vec<&'static str>) -> impl Strategy<Value = String> {
    let types = prop::collection::vec(prop::sample::select(PLY_TYPES), properties.len());
    (prop::sample::select(PLY_COUNTS), types).prop_map(move |(count, types)| {
        let mut s = format!("element {name} {count}\n");
        for (p, t) in properties.iter().zip(types) {
            s += &format!("property {t} {p}\n");
        }
        s
    })
}

/// PLY headers with random formats, element counts (up to 2^64), property and list
/// types, then ASCII numbers or a binary body of random length.
fn ply_structured() -> impl Strategy<Value = Vec<u8>> {
    let format = prop::sample::select(&["ascii 1.0", "binary_little_endian 1.0", "binary_big_endian 1.0", "binary 1.0", "ascii 2.0"][..]);
    let vertex = ply_element("vertex", vec!["x", "y", "z", "red", "green", "blue"]);
    let list_types = prop::sample::select(&["uchar", "char", "ushort", "int", "uint", "float", "double", "uint8"][..]);
    let face = (prop::sample::select(PLY_COUNTS), list_types.clone(), list_types, prop::sample::select(&["vertex_indices", "vertex_index", "indices"][..]))
        .prop_map(|(n, a, b, name)| format!("element face {n}\nproperty list {a} {b} {name}\n"));
    let body = prop_oneof![
        prop::collection::vec(any::<u8>(), 0..2048),
        prop::collection::vec(number_text(), 0..200).prop_map(|w| w.join(" ").into_bytes()),
    ];
    (format, vertex, face, any::<bool>(), body).prop_map(|(format, vertex, face, face_first, body)| {
        let elements = if face_first { format!("{face}{vertex}") } else { format!("{vertex}{face}") };
        let mut bytes = format!("ply\nformat {format}\n{elements}end_header\n").into_bytes();
        bytes.extend(body);
        bytes
    })
}

#[test]
fn ply() {
    let seeds = vec![PLY_ASCII_SEED.to_vec(), ply_binary_seed(false), ply_binary_seed(true)];
    fuzz("ply", seeds, Some(ply_structured().boxed()), parse_ply);
}
