//! OBJ, read line by line (each statement checked where it stands, so an error names
//! its line); material libraries through tobj. What is skipped or used: the module
//! docs of [`super`].

use super::{count, index_u32, Mesh, Triangles, DEFAULT_GREY};
use crate::error::{Error, Result};
use crate::files::excerpt;
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// Loads an OBJ file: its mesh, not yet validated, and its warnings.
pub(super) fn load(path: &Path) -> Result<(Mesh, Vec<String>)> {
    let mut reader = BufReader::with_capacity(1 << 20, crate::files::open(path, "mesh")?);
    let mut obj = Obj::new(path);
    let mut line = Vec::new();
    let mut line_no = 0;
    loop {
        line.clear();
        if reader.read_until(b'\n', &mut line).map_err(|e| Error::file(path, format!("cannot read the mesh: {e}")))? == 0 {
            break;
        }
        line_no += 1;
        // The byte-order mark some Windows tools write first.
        let text = if line_no == 1 { line.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&line) } else { &line[..] };
        obj.statement(line_no, text)?;
    }
    obj.finish()
}

/// The material key of faces with no (known) material: grey, or their vertices' colours.
const NO_MATERIAL: u32 = u32::MAX;
/// A vertex no face has used yet.
const UNUSED: u32 = u32::MAX - 1;

/// What the indices of an element point at, in the order of `v/vt/vn`.
const SLOTS: [&str; 3] = ["vertex", "texture coordinate", "normal"];

/// An element whose indices are read, for messages.
#[derive(Clone, Copy)]
enum Element {
    Face(usize),
    Line,
    Point,
}

impl std::fmt::Display for Element {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Element::Face(n) => write!(f, "face {n}"),
            Element::Line => f.write_str("line element"),
            Element::Point => f.write_str("point element"),
        }
    }
}

/// Statements read without a word: they mean nothing for a triangle mesh.
const QUIET: [&str; 4] = ["o", "g", "s", "mg"];

#[derive(Default)]
struct Obj {
    path: PathBuf,
    triangles: Triangles,
    /// The v, vt and vn statements so far: what indices may refer to.
    counts: [usize; 3],
    faces: usize,
    /// Whether the `v` lines carry colours (the first decides; all must agree).
    coloured: Option<bool>,
    /// Per file vertex, the material whose colour it took from the first face that used
    /// it (or [`UNUSED`]); a face of another material uses a copy, made once.
    vertex_material: Vec<u32>,
    copies: HashMap<(u32, u32), u32>,
    /// Every material the libraries define, by name: its key, an index into `colours`
    /// (diffuse colours).
    materials: HashMap<String, u32>,
    colours: Vec<[f32; 3]>,
    /// The `usemtl` in force: a key, or [`NO_MATERIAL`].
    material: u32,
    libraries: Vec<String>,
    /// Material libraries not found, those outside the OBJ's folder (not read), and those
    /// found but not read (with the first reason).
    missing_libraries: Vec<String>,
    outside_libraries: Vec<String>,
    unread_libraries: (Vec<String>, Option<String>),
    /// The `usemtl` in force if no library defines its material; the faces under such
    /// statements, and the first.
    undefined_usemtl: Option<String>,
    undefined_material: (usize, Option<String>),
    lines_and_points: usize,
    unknown: (usize, Option<String>),
    corners: Vec<u32>,
}

impl Obj {
    fn new(path: &Path) -> Obj {
        Obj { path: path.to_path_buf(), material: NO_MATERIAL, ..Obj::default() }
    }

    /// Reads one line; an error names the file (the OBJ, or a material library) and the line.
    fn statement(&mut self, line_no: usize, line: &[u8]) -> Result<()> {
        // A comment runs from `#` to the end of the line, and may hold any bytes.
        let line = line.iter().position(|&b| b == b'#').map_or(line, |end| &line[..end]);
        let Ok(text) = std::str::from_utf8(line) else { return Err(self.error(format!("line {line_no}: not UTF-8 text"))) };
        let text = text.trim();
        let mut words = text.split_ascii_whitespace();
        let Some(key) = words.next() else { return Ok(()) };
        // The rest of the line, for names that may hold spaces.
        let rest = text[key.len()..].trim();
        let checked = match key {
            "v" => self.vertex(line_no, text, words),
            "vt" => numbers(&mut words, 1..=3, || format!("line {line_no} (texture coordinate {}): expected `vt u [v [w]]` with numbers, got {}", self.counts[1] + 1, excerpt(text)))
                .map(|_| self.counts[1] += 1),
            "vn" => numbers(&mut words, 3..=3, || format!("line {line_no} (normal {}): expected `vn x y z` with numbers, got {}", self.counts[2] + 1, excerpt(text)))
                .map(|_| self.counts[2] += 1),
            "f" => self.face(line_no, words),
            "l" | "p" => {
                let element = if key == "l" { Element::Line } else { Element::Point };
                self.lines_and_points += 1;
                words.try_for_each(|w| self.index(line_no, element, w).map(drop))
            }
            "mtllib" => return self.material_library(rest),
            "usemtl" => {
                self.use_material(line_no, rest);
                Ok(())
            }
            _ if QUIET.contains(&key) => Ok(()),
            _ => {
                self.unknown.0 += 1;
                self.unknown.1.get_or_insert_with(|| format!("line {line_no}: {}", excerpt(text)));
                Ok(())
            }
        };
        checked.map_err(|m| self.error(m))
    }

    fn error(&self, message: String) -> Error {
        Error::file(&self.path, message)
    }

    /// `v x y z`, `v x y z w` (homogeneous: divided by w) or `v x y z r g b`.
    fn vertex<'a>(&mut self, line_no: usize, text: &str, words: impl Iterator<Item = &'a str>) -> Result<(), String> {
        let v = self.counts[0] + 1;
        let at = || format!("line {line_no} (vertex {v})");
        let mut n = [0.0f32; 6];
        let given = numbers_into(words, &mut n).filter(|k| [3, 4, 6].contains(k));
        let Some(given) = given else { return Err(format!("{}: expected `v x y z [w | r g b]` with numbers, got {}", at(), excerpt(text))) };
        let mut p = [n[0], n[1], n[2]];
        if given == 4 {
            if n[3] == 0.0 {
                return Err(format!("{}: w = 0; expected a non-zero weight", at()));
            }
            p = p.map(|c| c / n[3]);
        }
        if !p.iter().all(|c| c.is_finite()) {
            return Err(format!("{}: position {p:?} is not finite", at()));
        }
        if let Some(&far) = p.iter().find(|c| f64::from(c.abs()) > crate::geometry::camera::MAX_COORDINATE) {
            return Err(crate::geometry::camera::too_far_message(&at(), f64::from(far)));
        }
        let coloured = given == 6;
        match self.coloured {
            None => self.coloured = Some(coloured),
            Some(c) if c != coloured => {
                return Err(format!(
                    "{}: {} but vertex 1 {}; expected colours on every vertex or on none",
                    at(),
                    if coloured { "has a colour" } else { "has no colour" },
                    if c { "has one" } else { "has none" }
                ))
            }
            _ => {}
        }
        let colour = if coloured { [n[3], n[4], n[5]] } else { DEFAULT_GREY };
        if !colour.iter().all(|c| (0.0..=1.0).contains(c)) {
            return Err(format!("{}: colour {colour:?} is outside [0, 1]", at()));
        }
        index_u32(self.triangles.mesh.positions.len() + 1).map_err(|e| format!("{}: {e}", at()))?;
        self.triangles.mesh.positions.push(p);
        self.triangles.mesh.colors.push(colour);
        self.vertex_material.push(UNUSED);
        self.counts[0] += 1;
        Ok(())
    }

    /// `f` with its corners `v`, `v/vt`, `v//vn` or `v/vt/vn`; any number of them (the
    /// triangulation skips what is too few).
    fn face<'a>(&mut self, line_no: usize, words: impl Iterator<Item = &'a str>) -> Result<(), String> {
        self.faces += 1;
        let mut corners = std::mem::take(&mut self.corners);
        corners.clear();
        for word in words {
            let v = self.index(line_no, Element::Face(self.faces), word)?;
            corners.push(self.corner(v));
        }
        if let Some(name) = &self.undefined_usemtl {
            self.undefined_material.0 += 1;
            self.undefined_material.1.get_or_insert_with(|| name.clone());
        }
        self.triangles.polygon(&corners);
        self.corners = corners;
        Ok(())
    }

    /// The 0-based file vertex of one corner of `element`, every index of it checked
    /// against the elements defined so far (a negative one counts back from the last).
    fn index(&self, line_no: usize, element: Element, word: &str) -> Result<u32, String> {
        let at = || format!("line {line_no} ({element})");
        let mut vertex = 0;
        for (k, slot) in word.split('/').enumerate() {
            if k == SLOTS.len() {
                return Err(format!("{}: corner {} has more than three indices; expected v, v/vt, v//vn or v/vt/vn", at(), excerpt(word)));
            }
            if slot.is_empty() {
                if k == 0 {
                    return Err(format!("{}: corner {} has no vertex index; expected v, v/vt, v//vn or v/vt/vn", at(), excerpt(word)));
                }
                continue;
            }
            let (name, defined) = (SLOTS[k], self.counts[k] as u64);
            let out_of_range = || format!("{}: {name} index {} is out of range: expected 1..={defined} (or -1..=-{defined}) at that point of the file", at(), excerpt(slot));
            let i = match slot.parse::<i64>() {
                Ok(i) => i,
                // Digits past i64 are out of range too.
                Err(_) if slot.trim_start_matches(['-', '+']).bytes().all(|b| b.is_ascii_digit()) && slot.len() > 1 => return Err(out_of_range()),
                Err(_) => return Err(format!("{}: {name} index {} is not a whole number", at(), excerpt(slot))),
            };
            let resolved = match i {
                1.. if i as u64 <= defined => i as u64 - 1,
                ..=-1 if i.unsigned_abs() <= defined => defined - i.unsigned_abs(),
                _ => return Err(out_of_range()),
            };
            if k == 0 {
                vertex = resolved as u32;
            }
        }
        Ok(vertex)
    }

    /// The mesh vertex of file vertex `v` in a face of the current material.
    fn corner(&mut self, v: u32) -> u32 {
        let key = self.material;
        let taken = &mut self.vertex_material[v as usize];
        if self.coloured == Some(true) || *taken == key {
            return v;
        }
        let colour = if key == NO_MATERIAL { DEFAULT_GREY } else { self.colours[key as usize] };
        let mesh = &mut self.triangles.mesh;
        if *taken == UNUSED {
            *taken = key;
            mesh.colors[v as usize] = colour;
            return v;
        }
        *self.copies.entry((v, key)).or_insert_with(|| {
            mesh.positions.push(mesh.positions[v as usize]);
            mesh.colors.push(colour);
            (mesh.positions.len() - 1) as u32
        })
    }

    /// `mtllib a.mtl [b.mtl …]` (one name with spaces if a file has it whole). Beside
    /// the OBJ or below it; a missing one is a warning, and so is one elsewhere (an
    /// absolute path or `..`: a mesh from elsewhere must not make mvrefine read other
    /// files); a malformed one is an error naming it.
    fn material_library(&mut self, rest: &str) -> Result<()> {
        let whole = crate::files::is_inside(rest) && self.dir().join(rest).is_file();
        let names: Vec<&str> = if whole { vec![rest] } else { rest.split_ascii_whitespace().collect() };
        for name in names {
            if self.libraries.iter().any(|l| l == name) {
                continue;
            }
            self.libraries.push(name.to_string());
            if !crate::files::is_inside(name) {
                self.outside_libraries.push(name.to_string());
                continue;
            }
            let path = self.dir().join(name);
            let bytes = match std::fs::metadata(&path) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    self.missing_libraries.push(name.to_string());
                    continue;
                }
                // A regular file, read up to its size: never a device or a pipe.
                _ => crate::files::read_regular(&path, "material library"),
            };
            let text = match bytes {
                Ok(bytes) => String::from_utf8_lossy(&bytes).into_owned(),
                Err(e) => {
                    self.unread(name, e.to_string());
                    continue;
                }
            };
            check_mtl(&text).map_err(|m| Error::file(&path, m))?;
            match tobj::load_mtl_buf(&mut text.as_bytes()) {
                Ok((materials, _)) => {
                    for m in materials {
                        if !self.materials.contains_key(&m.name) {
                            self.materials.insert(m.name, self.colours.len() as u32);
                            self.colours.push(m.diffuse.unwrap_or(DEFAULT_GREY));
                        }
                    }
                }
                Err(e) => self.unread(name, e.to_string()),
            }
        }
        Ok(())
    }

    fn unread(&mut self, name: &str, reason: String) {
        self.unread_libraries.0.push(name.to_string());
        self.unread_libraries.1.get_or_insert(reason);
    }

    fn dir(&self) -> PathBuf {
        self.path.parent().map(Path::to_path_buf).unwrap_or_default()
    }

    /// `usemtl NAME`: the faces that follow take its diffuse colour (grey if no library
    /// defines it).
    fn use_material(&mut self, line_no: usize, name: &str) {
        self.material = self.materials.get(name).copied().unwrap_or(NO_MATERIAL);
        self.undefined_usemtl = (self.material == NO_MATERIAL && !name.is_empty()).then(|| format!("line {line_no}: {}", excerpt(name)));
    }

    fn finish(self) -> Result<(Mesh, Vec<String>)> {
        // What may explain a file with nothing to draw goes into that error too.
        let mut explaining = Vec::new();
        if self.lines_and_points > 0 {
            let n = self.lines_and_points;
            explaining.push(format!("ignored {n} line (l) and point (p) element{}", if n == 1 { "" } else { "s" }));
        }
        if let (n @ 1.., Some(first)) = &self.unknown {
            explaining.push(format!("ignored {} (first: {first})", count(*n, "unknown statement")));
        }
        let (mesh, mut warnings) = self.triangles.finish(&self.path, explaining)?;
        // Materials colour only vertices without colours of their own.
        if self.coloured != Some(true) {
            let libraries = |names: &[String], what: &str| {
                let plural = if names.len() == 1 { "library" } else { "libraries" };
                format!("material {plural} {} {what}: faces without vertex colours are grey", name_list(names))
            };
            if !self.missing_libraries.is_empty() {
                warnings.push(libraries(&self.missing_libraries, "not found"));
            }
            if !self.outside_libraries.is_empty() {
                warnings.push(libraries(&self.outside_libraries, "not read (expected a path inside the mesh's folder: relative, without `..`)"));
            }
            if let (names, Some(reason)) = &self.unread_libraries {
                warnings.push(libraries(names, &format!("not read ({reason})")));
            }
            let all_read = self.missing_libraries.is_empty() && self.outside_libraries.is_empty() && self.unread_libraries.0.is_empty();
            if let (n @ 1.., Some(first)) = &self.undefined_material {
                if all_read {
                    warnings.push(format!("no material library defines the material of {} (first: {first}): grey instead", count(*n, "face")));
                }
            }
        }
        Ok((mesh, warnings))
    }
}

/// Names from the file for a warning: the first 8 (each as it is, or quoted and cut
/// where long or odd: [`excerpt`]), then how many more.
fn name_list(names: &[String]) -> String {
    const SHOWN: usize = 8;
    let shown = |n: &String| if n.len() <= 80 && !n.chars().any(char::is_control) { n.clone() } else { excerpt(n) };
    let mut list: Vec<String> = names.iter().take(SHOWN).map(shown).collect();
    if names.len() > SHOWN {
        list.push(format!("{} more", names.len() - SHOWN));
    }
    match list.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} and {last}", rest.join(", ")),
        _ => list.join(""),
    }
}

/// Parses the numbers of `words` into `out`: how many there were, or None if one is not
/// a number or there are more than `out` holds.
fn numbers_into<'a>(words: impl Iterator<Item = &'a str>, out: &mut [f32]) -> Option<usize> {
    let mut n = 0;
    for w in words {
        *out.get_mut(n)? = w.parse().ok()?;
        n += 1;
    }
    Some(n)
}

/// Checks that `words` are `range` numbers (their values are not used).
fn numbers<'a>(words: &mut impl Iterator<Item = &'a str>, range: std::ops::RangeInclusive<usize>, message: impl FnOnce() -> String) -> Result<(), String> {
    let mut n = [0.0f32; 3];
    match numbers_into(words, &mut n) {
        Some(k) if range.contains(&k) => Ok(()),
        _ => Err(message()),
    }
}

/// Checks the colour lines of a material file have three numbers (tobj panics otherwise).
fn check_mtl(text: &str) -> std::result::Result<(), String> {
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if let Some(key @ ("Ka" | "Kd" | "Ks" | "Ke")) = words.next() {
            let values: Vec<&str> = words.collect();
            if values.len() < 3 || values[..3].iter().any(|w| w.parse::<f32>().is_err()) {
                return Err(format!("line {}: `{key}` needs three numbers (r g b), got {}", n + 1, excerpt(line.trim())));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{err, loaded, Dir};
    use super::*;

    const TRI: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";

    #[test]
    fn vertex_colours_quads_and_merged_objects() {
        let d = Dir::new("obj");
        let (m, warnings) = loaded(
            &d,
            "a.obj",
            b"o first\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nf 1 2 3 4\n\
              o second\ns 1\nv 0 0 1 0.2 0.2 0.2\nv 1 0 1 0.2 0.2 0.2\nv 1 1 1 0.2 0.2 0.2\nf -3 -2 -1\n",
        );
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]], "the quad is a fan; -3 -2 -1 are the last three");
        assert_eq!(m.positions.len(), 7);
        assert_eq!(m.colors[0], [1.0, 0.0, 0.0]);
        assert_eq!(m.bounds(), ([0.0; 3], [1.0; 3]));
        assert!(warnings.is_empty(), "{warnings:?}");
    }

    #[test]
    fn faces_of_two_vertices_are_skipped() {
        let d = Dir::new("two");
        let (m, warnings) = loaded(&d, "two.obj", format!("{TRI}v 1 1 0\nf 1 2\nf 1 2 3\nf 3\nf 2 4 3\nf 1 4\n").as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [1, 3, 2]]);
        assert_eq!(warnings, ["skipped 3 faces of fewer than 3 vertices"]);
    }

    #[test]
    fn repeated_vertices_are_dropped_and_what_is_left_kept_if_a_polygon() {
        let d = Dir::new("repeat");
        // A triangle written as a quad, a quad closed on its first vertex, and two
        // faces that keep 2 distinct vertices.
        let text = format!("{TRI}v 1 1 0\nf 1 2 2 3\nf 1 2 4 3 1\nf 1 1 2\nf 3 3 3\n");
        let (m, warnings) = loaded(&d, "r.obj", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 1, 3], [0, 3, 2]]);
        assert_eq!(warnings, ["skipped 2 faces that repeat a vertex (fewer than 3 distinct vertices)", "kept 2 faces that repeat a vertex, without the repeats"]);
    }

    #[test]
    fn zero_area_triangles_are_skipped() {
        let d = Dir::new("zero");
        // Vertex 4 lies on the line through 1 and 2; vertex 5 sits on vertex 1.
        let text = format!("{TRI}v 2 0 0\nv 0 0 0\nf 1 2 4\nf 1 5 3\nf 1 2 3\nf 1 4 2 3\n");
        let (m, warnings) = loaded(&d, "z.obj", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 1, 2]], "the quad 1 4 2 3 keeps its half 1 2 3");
        assert_eq!(warnings, ["skipped 3 zero-area triangles"]);
    }

    #[test]
    fn lines_points_and_unknown_statements_are_ignored_and_counted() {
        let d = Dir::new("ignored");
        let text = format!("# a comment\ng walls\nmg 1\n{TRI}vt 0.5\nvn 0 0 1\nvp 0.5\nl 1 2 3\np 1\np 2 -1\nf 1/1/1 2//1 3/1 # inline comment\ncurv 0 1 2\ncstype bspline\n");
        let (m, warnings) = loaded(&d, "l.obj", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert_eq!(warnings, ["ignored 3 line (l) and point (p) elements", "ignored 3 unknown statements (first: line 9: \"vp 0.5\")"]);
        let (_, warnings) = loaded(&d, "one.obj", format!("{TRI}l 1 2\nf 1 2 3\n").as_bytes());
        assert_eq!(warnings, ["ignored 1 line (l) and point (p) element"]);
    }

    #[test]
    fn negative_indices_count_back_from_the_last_vertex() {
        let d = Dir::new("negative");
        let text = format!("{TRI}f -3 -2 -1\nv 5 5 0\nv 6 5 0\nf -1 -4 -2\nvt 0 0\nvn 0 0 1\nf -5/-1/-1 2/1/1 -1//-1\n");
        let (m, _) = loaded(&d, "n.obj", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [4, 1, 3], [0, 1, 4]]);
        // Resolved, an index before the first vertex is out of range.
        let e = err(&d.write("far.obj", format!("{TRI}f -1 -2 -4\n").as_bytes()));
        assert!(e.contains("far.obj") && e.contains("line 4 (face 1): vertex index \"-4\" is out of range: expected 1..=3 (or -1..=-3)"), "{e}");
        let e = err(&d.write("zero.obj", format!("{TRI}f 0 1 2\n").as_bytes()));
        assert!(e.contains("vertex index \"0\" is out of range"), "{e}");
        let e = err(&d.write("normal.obj", format!("{TRI}vn 0 0 1\nf 1//1 2//2 3//1\n").as_bytes()));
        assert!(e.contains("line 5 (face 1): normal index \"2\" is out of range: expected 1..=1"), "{e}");
        let e = err(&d.write("big.obj", format!("{TRI}f 1 2 99999999999999999999\n").as_bytes()));
        assert!(e.contains("vertex index \"99999999999999999999\" is out of range"), "{e}");
    }

    #[test]
    fn material_diffuse_then_grey() {
        let d = Dir::new("mtl");
        d.write("m.mtl", b"newmtl red\nKd 0.8 0.1 0.1\nnewmtl blue\nKd 0 0 1\n");
        let (m, warnings) = loaded(&d, "b.obj", format!("mtllib m.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert_eq!((m.colors, warnings), (vec![[0.8, 0.1, 0.1]; 3], Vec::<String>::new()));
        let (m, _) = loaded(&d, "c.obj", format!("{TRI}f 1 2 3\n").as_bytes());
        assert_eq!(m.colors, vec![DEFAULT_GREY; 3]);
        // Vertices on the border of two materials are copied, one colour each.
        let (m, _) = loaded(&d, "two.obj", format!("mtllib m.mtl\n{TRI}v 1 1 0\nusemtl red\nf 1 2 3\nusemtl blue\nf 2 4 3\nf 4 3 2\n").as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [4, 3, 5], [3, 5, 4]]);
        assert_eq!(m.positions[4], m.positions[1]);
        assert_eq!((m.colors[1], m.colors[4], m.colors[3]), ([0.8, 0.1, 0.1], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]));
        // A material no library defines: grey, and said.
        let (m, warnings) = loaded(&d, "u.obj", format!("mtllib m.mtl\n{TRI}usemtl green\nf 1 2 3\n").as_bytes());
        assert_eq!(m.colors, vec![DEFAULT_GREY; 3]);
        assert_eq!(warnings, ["no material library defines the material of 1 face (first: line 5: \"green\"): grey instead"]);
        // A malformed library is an error naming it and its line.
        d.write("bad.mtl", b"newmtl red\nKd 0.8\n");
        let e = err(&d.write("d.obj", format!("mtllib bad.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes()));
        assert!(e.contains("bad.mtl") && e.contains("line 2") && e.contains("Kd"), "{e}");
    }

    #[test]
    fn a_missing_material_library_is_a_warning() {
        let d = Dir::new("nomtl");
        let (m, warnings) = loaded(&d, "a.obj", format!("mtllib lib.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert_eq!(m.colors, vec![DEFAULT_GREY; 3]);
        assert_eq!(warnings, ["material library lib.mtl not found: faces without vertex colours are grey"]);
        // Vertex colours do not need it.
        let (m, warnings) = loaded(&d, "b.obj", b"mtllib lib.mtl\nv 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nusemtl red\nf 1 2 3\n");
        assert_eq!((m.colors[2], warnings), ([1.0, 0.0, 0.0], Vec::<String>::new()));
        // Several missing: one line; long names cut.
        let long = "x".repeat(100);
        let (_, warnings) = loaded(&d, "many.obj", format!("mtllib a.mtl b.mtl\nmtllib {long}\n{TRI}f 1 2 3\n").as_bytes());
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(warnings[0].starts_with("material libraries a.mtl, b.mtl and \"xxx") && warnings[0].ends_with("(100 bytes in all) not found: faces without vertex colours are grey"), "{warnings:?}");
        // Two libraries on one line, one of them there.
        d.write("m.mtl", b"newmtl red\nKd 1 0 0\n");
        let (m, warnings) = loaded(&d, "c.obj", format!("mtllib m.mtl gone.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert_eq!((m.colors[0], warnings), ([1.0, 0.0, 0.0], vec!["material library gone.mtl not found: faces without vertex colours are grey".to_string()]));
    }

    #[test]
    fn material_libraries_outside_the_folder_or_not_files_are_not_read() {
        let d = Dir::new("outside");
        // A real library one folder up and one below: only the one below is read.
        std::fs::create_dir(d.join("sub")).unwrap();
        d.write("sub/m.mtl", b"newmtl red\nKd 1 0 0\n");
        std::fs::create_dir(d.join("mesh")).unwrap();
        d.write("m.mtl", b"newmtl red\nKd 1 0 0\n");
        let (m, warnings) = loaded(&d, "mesh/up.obj", format!("mtllib ../m.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert_eq!(m.colors, vec![DEFAULT_GREY; 3]);
        assert_eq!(warnings, ["material library ../m.mtl not read (expected a path inside the mesh's folder: relative, without `..`): faces without vertex colours are grey"]);
        let (m, warnings) = loaded(&d, "below.obj", format!("mtllib ./sub/m.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert_eq!((m.colors[0], warnings), ([1.0, 0.0, 0.0], Vec::<String>::new()));
        let absolute = d.join("m.mtl").display().to_string();
        let (_, warnings) = loaded(&d, "abs.obj", format!("mtllib {absolute}\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert!(warnings.len() == 1 && warnings[0].contains("not read (expected a path inside the mesh's folder"), "{warnings:?}");
        // A link beside the mesh to a device is not read (it would never end).
        std::os::unix::fs::symlink("/dev/zero", d.join("zero.mtl")).unwrap();
        let (_, warnings) = loaded(&d, "zero.obj", format!("mtllib zero.mtl\n{TRI}usemtl red\nf 1 2 3\n").as_bytes());
        assert!(warnings.len() == 1 && warnings[0].contains("zero.mtl not read") && warnings[0].contains("not a regular file"), "{warnings:?}");
    }

    #[test]
    fn windows_files_and_weighted_vertices() {
        let d = Dir::new("crlf");
        let (m, warnings) = loaded(&d, "w.obj", b"\xEF\xBB\xBFv 0 0 0\r\nv 2 0 0 2\r\nv 0 1 0 1\r\nf 1 2 3\r\n");
        assert_eq!((m.positions[1], warnings), ([1.0, 0.0, 0.0], Vec::<String>::new()));
        // A comment may hold bytes that are not UTF-8; a statement may not.
        let mut latin1 = b"# caf\xe9\n".to_vec();
        latin1.extend_from_slice(format!("{TRI}f 1 2 3\n").as_bytes());
        assert_eq!(loaded(&d, "latin1b.obj", &latin1).0.triangles.len(), 1);
    }

    #[test]
    fn errors_name_the_line() {
        let d = Dir::new("objbad");
        let cases: [(&str, &[u8], &str); 12] = [
            ("nan.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "line 2 (vertex 2): position"),
            ("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n", "line 5 (face 2): vertex index \"9\" is out of range"),
            ("garbage.obj", b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", "line 2 (vertex 2): expected `v x y z [w | r g b]` with numbers"),
            ("empty.obj", b"# nothing\n", "no usable triangles: the file has no faces"),
            ("lines.obj", b"v 0 0 0\nv 1 0 0\nl 1 2\n", "no usable triangles: the file has no faces (ignored 1 line (l) and point (p) element)"),
            ("flat.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 2\n", "no usable triangles: 0 of 2 faces had 3 distinct vertices and non-zero area"),
            ("face.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 3\n", "line 4 (face 1): vertex index \"x\" is not a whole number"),
            ("corner.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 /3\n", "line 4 (face 1): corner \"/3\" has no vertex index"),
            ("mixed.obj", b"v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 3 (vertex 3): has no colour but vertex 1 has one"),
            ("colour.obj", b"v 0 0 0 2 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n", "line 1 (vertex 1): colour [2.0, 0.0, 0.0] is outside [0, 1]"),
            ("far.obj", b"v 0 0 0\nv 1e9 0 0\nv 0 1 0\nf 1 2 3\n", "line 2 (vertex 2) has a coordinate of 1e9 m"),
            ("line.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 7\nf 1 2 3\n", "line 4 (line element): vertex index \"7\" is out of range"),
        ];
        for (name, text, want) in cases {
            let e = err(&d.write(name, text));
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        }
        let e = err(&d.write("utf8.obj", b"v 0 0 4\n\xff\xfe\x00v 1 0 4\nf 1 2 3\n"));
        assert!(e.contains("line 2: not UTF-8 text"), "{e}");
    }
}
