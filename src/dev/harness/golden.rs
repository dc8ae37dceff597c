//! Golden cases from other frameworks (`kernel-test --golden DIR`): each case folder
//! holds `case.json` and NumPy `.npy` files (C order, `<f4` floats, `<u4` ids). The
//! case names an op, its params, its inputs and expected outputs, optionally the
//! upstream gradients and expected input gradients, and a tolerance. An element
//! passes when |got − want| ≤ abs + rel·|want|. The ops and their names are in
//! docs/golden.md; each op module's `checks::DEV` names its runner (`dev::registry::golden_ops`).

use crate::error::{shorten, Error, Result};
use crate::files::excerpt;
use crate::vk::Context;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// An array read from, or compared with, an `.npy` file.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub dims: Vec<usize>,
    pub data: ArrayData,
}

#[derive(Clone, Debug, PartialEq)]
pub enum ArrayData {
    F32(Vec<f32>),
    U32(Vec<u32>),
}

impl Array {
    pub fn f32(dims: &[usize], data: Vec<f32>) -> Array {
        Array { dims: dims.to_vec(), data: ArrayData::F32(data) }
    }
}

/// A loaded case: what a runner gets.
pub struct GoldenCase {
    pub name: String,
    pub op: String,
    pub params: serde_json::Map<String, serde_json::Value>,
    pub inputs: BTreeMap<String, Array>,
    /// Upstream gradients by name (`dy` for output `y`), where the case has `grads`.
    pub upstream: BTreeMap<String, Array>,
    /// The params the runner asked for: any other param in the case is an error.
    read_params: std::cell::RefCell<std::collections::BTreeSet<String>>,
}

/// The largest integer param (a stride, factor, group count…): bounds the arithmetic
/// done with params from files, so that nothing wraps or overflows.
pub const MAX_INT_PARAM: u64 = 1 << 16;

/// What a runner computes: outputs by name, and gradients by name (`dx` for input
/// `x`) where the case gave upstream gradients.
#[derive(Default)]
pub struct GoldenResult {
    pub outputs: BTreeMap<String, Array>,
    pub grads: BTreeMap<String, Array>,
}

pub type GoldenRunner = fn(&Context, &GoldenCase) -> Result<GoldenResult>;

/// The ops that cases can name, with their runners (`dev::registry::golden_ops`).
pub type GoldenOps = [(&'static str, GoldenRunner)];

impl GoldenCase {
    fn error(&self, message: impl std::fmt::Display) -> Error {
        Error::InvalidArgument(format!("golden case {}: {message}", self.name))
    }

    /// The f32 input `name` with its shape; an error naming the case if missing.
    pub fn input_f32(&self, name: &str) -> Result<(&[usize], &[f32])> {
        match self.inputs.get(name) {
            Some(Array { dims, data: ArrayData::F32(v) }) => Ok((dims, v)),
            Some(_) => Err(self.error(format!("input `{name}` must be <f4"))),
            None => Err(self.error(format!("input `{name}` is missing (op {} needs it)", self.op))),
        }
    }

    pub fn input_u32(&self, name: &str) -> Result<(&[usize], &[u32])> {
        match self.inputs.get(name) {
            Some(Array { dims, data: ArrayData::U32(v) }) => Ok((dims, v)),
            Some(_) => Err(self.error(format!("input `{name}` must be <u4"))),
            None => Err(self.error(format!("input `{name}` is missing (op {} needs it)", self.op))),
        }
    }

    /// The upstream gradient `name` (e.g. `dy`), if the case has gradients.
    pub fn upstream_f32(&self, name: &str) -> Result<Option<(&[usize], &[f32])>> {
        match self.upstream.get(name) {
            Some(Array { dims, data: ArrayData::F32(v) }) => Ok(Some((dims, v))),
            Some(_) => Err(self.error(format!("gradient `{name}` must be <f4"))),
            None => Ok(None),
        }
    }

    /// The upstream gradient `name` as a tensor of shape `dims` (that of its output), if
    /// the case has gradients.
    pub fn upstream_tensor(&self, ctx: &Context, name: &str, dims: &[usize]) -> Result<Option<crate::Tensor>> {
        match self.upstream_f32(name)? {
            Some((got, data)) => {
                self.expect_dims(name, got, dims)?;
                Ok(Some(ctx.tensor_from_f32(dims, data)?))
            }
            None => Ok(None),
        }
    }

    pub fn param_f64(&self, name: &str, default: Option<f64>) -> Result<f64> {
        self.read_params.borrow_mut().insert(name.to_string());
        match self.params.get(name) {
            Some(v) => v.as_f64().filter(|v| v.is_finite()).ok_or_else(|| self.error(format!("param `{name}` must be a finite number, got {v}"))),
            None => default.ok_or_else(|| self.error(format!("param `{name}` is missing"))),
        }
    }

    /// An integer param in 0..=[`MAX_INT_PARAM`].
    pub fn param_usize(&self, name: &str, default: Option<usize>) -> Result<usize> {
        self.read_params.borrow_mut().insert(name.to_string());
        match self.params.get(name) {
            Some(v) => v
                .as_u64()
                .filter(|&v| v <= MAX_INT_PARAM)
                .map(|v| v as usize)
                .ok_or_else(|| self.error(format!("param `{name}` must be an integer from 0 to {MAX_INT_PARAM}, got {v}"))),
            None => default.ok_or_else(|| self.error(format!("param `{name}` is missing"))),
        }
    }

    /// Fails on a param the runner did not ask for (a typo would otherwise run the op
    /// with its default silently).
    fn check_no_unknown_params(&self) -> Result<()> {
        let read = self.read_params.borrow();
        match self.params.keys().find(|k| !read.contains(*k)) {
            Some(k) => {
                let known: Vec<&str> = read.iter().map(String::as_str).collect();
                Err(self.error(format!("unknown param `{k}` for op {} (it reads: {})", self.op, if known.is_empty() { "none".into() } else { known.join(", ") })))
            }
            None => Ok(()),
        }
    }

    /// Fails unless `dims` equals `expected` (for inputs whose shapes must agree).
    pub fn expect_dims(&self, what: &str, dims: &[usize], expected: &[usize]) -> Result<()> {
        if dims != expected {
            return Err(self.error(format!("`{what}` has shape {dims:?}, expected {expected:?}")));
        }
        Ok(())
    }
}

/// The verdict on one case: the worst element of each compared array.
#[derive(Debug)]
pub struct CaseReport {
    pub name: String,
    pub op: String,
    /// (array name, index of the worst element, got, want, passed)
    pub arrays: Vec<(String, usize, f64, f64, bool)>,
    pub passed: bool,
}

/// Runs every case folder under `dir` (sorted by name), or `dir` alone if it is one. Errors in a case (a missing
/// file, a shape that does not fit, an unknown op) fail that case, with the reason.
pub fn run_dir(ctx: &Context, dir: &Path, ops: &GoldenOps) -> Result<Vec<std::result::Result<CaseReport, String>>> {
    // A case folder itself: that one case.
    if dir.join("case.json").is_file() {
        return Ok(vec![run_case(ctx, dir, ops).map_err(|e| e.to_string())]);
    }
    let mut folders: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::file(dir, format!("cannot read the golden folder: {e}")))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("case.json").is_file())
        .collect();
    folders.sort();
    if folders.is_empty() {
        return Err(Error::file(dir, "no case folders (with a case.json) inside"));
    }
    Ok(folders.iter().map(|f| run_case(ctx, f, ops).map_err(|e| e.to_string())).collect())
}

/// A case folder read and checked: everything [`run_case`] needs before device work.
pub struct LoadedCase {
    pub case: GoldenCase,
    pub runner: GoldenRunner,
    /// Expected outputs by name (never empty).
    pub outputs: BTreeMap<String, Array>,
    /// Expected input gradients by name (`dx` for input `x`).
    pub expected_grads: BTreeMap<String, Array>,
    /// Tolerances, finite and non-negative: |got − want| ≤ abs + rel·|want|.
    pub abs: f64,
    pub rel: f64,
}

pub fn run_case(ctx: &Context, folder: &Path, ops: &GoldenOps) -> Result<CaseReport> {
    let LoadedCase { case, runner, outputs, expected_grads, abs, rel } = load_case(folder, ops)?;
    // The case's failures name its file too.
    let json_path = folder.join("case.json");
    let in_file = |e: Error| match e {
        Error::File { .. } => e,
        other => Error::file(&json_path, other),
    };
    let result = runner(ctx, &case).map_err(in_file)?;
    case.check_no_unknown_params().map_err(in_file)?;
    let mut report = CaseReport { name: case.name.clone(), op: case.op.clone(), arrays: Vec::new(), passed: true };
    for (expected, got, kind) in [(&outputs, &result.outputs, "output"), (&expected_grads, &result.grads, "gradient")] {
        for (k, want) in expected {
            let got = got.get(k).ok_or_else(|| in_file(case.error(format!("the op produced no {kind} `{k}`"))))?;
            let (index, g, w, ok) = compare(&case, k, got, want, abs, rel).map_err(in_file)?;
            report.passed &= ok;
            report.arrays.push((k.clone(), index, g, w, ok));
        }
    }
    Ok(report)
}

/// Reads and checks the case in `folder`: its case.json and the arrays it names.
pub fn load_case(folder: &Path, ops: &GoldenOps) -> Result<LoadedCase> {
    let name = folder.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let file_error = |path: &Path, message: String| Error::file(path, format!("golden case {name}: {message}"));
    let json_path = folder.join("case.json");
    let text = std::fs::read_to_string(&json_path).map_err(|e| file_error(&json_path, e.to_string()))?;
    let spec: serde_json::Value = serde_json::from_str(&text).map_err(|e| file_error(&json_path, format!("not valid JSON: {}", shorten(e))))?;
    let field = |key: &str| spec.get(key);
    let op = field("op").and_then(|v| v.as_str()).ok_or_else(|| file_error(&json_path, "field `op` (a string) is missing".into()))?;
    let runner = ops.iter().find(|(n, _)| *n == op).map(|(_, r)| *r).ok_or_else(|| {
        let known: Vec<&str> = ops.iter().map(|(n, _)| *n).collect();
        file_error(&json_path, format!("unknown op `{}`; known: {}", shorten(op), known.join(", ")))
    })?;
    let files = |key: &str| -> Result<BTreeMap<String, PathBuf>> {
        match field(key) {
            None => Ok(BTreeMap::new()),
            Some(serde_json::Value::Object(m)) => m
                .iter()
                .map(|(k, v)| match v.as_str() {
                    // Longer names cannot exist (NAME_MAX), and would fill the message.
                    Some(f) if f.len() > 255 => Err(file_error(&json_path, format!("`{key}.{}`: a file name of {} bytes, expected at most 255", shorten(k), f.len()))),
                    // A case from elsewhere reads only the arrays of its own folder.
                    Some(f) if !crate::files::is_inside(f) => {
                        Err(file_error(&json_path, format!("`{key}.{}`: {}: expected a file inside the case's folder (relative, without `..`)", shorten(k), excerpt(f))))
                    }
                    Some(f) => Ok((k.clone(), folder.join(f))),
                    None => Err(file_error(&json_path, format!("`{key}.{}` must be a file name", shorten(k)))),
                })
                .collect(),
            Some(_) => Err(file_error(&json_path, format!("`{key}` must be an object of name: file"))),
        }
    };
    let load = |m: BTreeMap<String, PathBuf>| -> Result<BTreeMap<String, Array>> {
        m.into_iter().map(|(k, p)| read_npy(&p).map(|a| (k, a)).map_err(|e| file_error(&p, e))).collect()
    };
    let inputs = load(files("inputs")?)?;
    let outputs = load(files("outputs")?)?;
    if outputs.is_empty() {
        return Err(file_error(&json_path, "`outputs` names no expected output".into()));
    }
    // `grads` holds upstream gradients (d<output>) and expected input gradients (d<input>).
    let mut upstream = BTreeMap::new();
    let mut expected_grads = BTreeMap::new();
    for (k, a) in load(files("grads")?)? {
        let base = k.strip_prefix('d').unwrap_or(&k);
        if outputs.contains_key(base) {
            upstream.insert(k, a);
        } else if inputs.contains_key(base) {
            expected_grads.insert(k, a);
        } else {
            return Err(file_error(&json_path, format!("gradient `{}` names neither an output nor an input", shorten(&k))));
        }
    }
    let (rel, abs) = tolerance(field("tol")).map_err(|m| file_error(&json_path, m))?;
    let params = match field("params") {
        None => serde_json::Map::new(),
        Some(serde_json::Value::Object(m)) => m.clone(),
        Some(other) => return Err(file_error(&json_path, format!("`params` must be an object of name: value, got {}", excerpt(&other.to_string())))),
    };
    let case = GoldenCase { name, op: op.to_string(), params, inputs, upstream, read_params: Default::default() };
    Ok(LoadedCase { case, runner, outputs, expected_grads, abs, rel })
}

/// The case's `tol` object: (rel, abs), defaults 1e-4 and 1e-5; only those two keys,
/// each a finite number ≥ 0.
fn tolerance(tol: Option<&serde_json::Value>) -> std::result::Result<(f64, f64), String> {
    let tol = match tol {
        None => return Ok((1e-4, 1e-5)),
        Some(serde_json::Value::Object(m)) => m,
        Some(other) => return Err(format!("`tol` must be an object {{\"rel\": …, \"abs\": …}}, got {}", excerpt(&other.to_string()))),
    };
    if let Some(k) = tol.keys().find(|k| !matches!(k.as_str(), "rel" | "abs")) {
        return Err(format!("`tol`: unknown key {}; expected `rel` and `abs`", excerpt(k)));
    }
    let get = |key: &str, default: f64| match tol.get(key) {
        None => Ok(default),
        Some(v) => v.as_f64().filter(|x| x.is_finite() && *x >= 0.0).ok_or_else(|| format!("`tol.{key}` must be a finite number ≥ 0, got {}", excerpt(&v.to_string()))),
    };
    Ok((get("rel", 1e-4)?, get("abs", 1e-5)?))
}

/// The worst element of `got` against `want`: (index, got, want, passed).
fn compare(case: &GoldenCase, name: &str, got: &Array, want: &Array, abs: f64, rel: f64) -> Result<(usize, f64, f64, bool)> {
    if got.dims != want.dims {
        return Err(case.error(format!("`{name}`: computed shape {:?}, the case expects {:?}", got.dims, want.dims)));
    }
    let as_f64 = |a: &Array| -> Vec<f64> {
        match &a.data {
            ArrayData::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            ArrayData::U32(v) => v.iter().map(|&x| f64::from(x)).collect(),
        }
    };
    let (g, w) = (as_f64(got), as_f64(want));
    let mut worst = (0, 0.0, 0.0, f64::NEG_INFINITY);
    let mut passed = true;
    for (i, (&gi, &wi)) in g.iter().zip(&w).enumerate() {
        let err = if (gi - wi).is_nan() { f64::INFINITY } else { (gi - wi).abs() };
        let bound = abs + rel * wi.abs();
        passed &= err <= bound;
        let score = err / bound.max(f64::MIN_POSITIVE);
        if score > worst.3 {
            worst = (i, gi, wi, score);
        }
    }
    Ok((worst.0, worst.1, worst.2, passed))
}

/// Reads a C-order `<f4` or `<u4` `.npy` file.
pub fn read_npy(path: &Path) -> std::result::Result<Array, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    check_npy_header(&bytes)?;
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| format!("not a .npy file: {}", shorten(e)))?;
    if npy.order() != npyz::Order::C {
        return Err("expected C order (fortran_order False)".into());
    }
    let dims: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    // The data must be in the file: 4 bytes an element (both dtypes read are 4 bytes).
    let elements = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).filter(|&n| n.saturating_mul(4) <= bytes.len());
    if elements.is_none() {
        return Err(format!("shape {dims:?} needs more data than the file's {} bytes", bytes.len()));
    }
    let dtype = match npy.dtype() {
        npyz::DType::Plain(ty) => ty.to_string(),
        other => return Err(format!("dtype {}: expected <f4 (floats) or <u4 (ids)", other.descr())),
    };
    let data = match dtype.as_str() {
        "<f4" => ArrayData::F32(npy.into_vec::<f32>().map_err(|e| format!("truncated or malformed data: {e}"))?),
        "<u4" => ArrayData::U32(npy.into_vec::<u32>().map_err(|e| format!("truncated or malformed data: {e}"))?),
        other => return Err(format!("dtype {other}: expected <f4 (floats) or <u4 (ids)")),
    };
    Ok(Array { dims, data })
}

/// Largest `.npy` header read: numpy's own limit.
const MAX_NPY_HEADER: usize = 10_000;
/// Deepest bracket nesting of a `.npy` header read: npyz's parser of the header's Python
/// literal takes time exponential in the nesting (12 `{` take seconds, 16 minutes); a
/// plain array's header nests 2 deep, a structured dtype's 3 or 4.
const MAX_NPY_NESTING: usize = 4;

/// Checks a `.npy` header before npyz reads it: at most [`MAX_NPY_HEADER`] bytes, at
/// most [`MAX_NPY_NESTING`] brackets deep, and sides whose product stays below 2^64 (npyz's
/// element count and strides would overflow, a panic in debug builds). Headers that cannot be
/// located are left to npyz to refuse.
fn check_npy_header(bytes: &[u8]) -> std::result::Result<(), String> {
    let (len, start) = match bytes {
        [0x93, b'N', b'U', b'M', b'P', b'Y', 1, _, a, b, ..] => (u16::from_le_bytes([*a, *b]) as usize, 10),
        [0x93, b'N', b'U', b'M', b'P', b'Y', 2 | 3, _, a, b, c, d, ..] => (u32::from_le_bytes([*a, *b, *c, *d]) as usize, 12),
        _ => return Ok(()),
    };
    if len > MAX_NPY_HEADER {
        return Err(format!("a header of {len} bytes: expected at most {MAX_NPY_HEADER} (numpy's limit)"));
    }
    let header = &bytes[start.min(bytes.len())..(start + len).min(bytes.len())];
    let (mut depth, mut deepest) = (0usize, 0usize);
    for &c in header {
        match c {
            b'(' | b'[' | b'{' => depth += 1,
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        deepest = deepest.max(depth);
    }
    if deepest > MAX_NPY_NESTING {
        return Err(format!("the header nests brackets {deepest} deep: expected at most {MAX_NPY_NESTING} (a plain array's header nests 2)"));
    }
    let Some(at) = header.windows(5).position(|w| w == b"shape") else { return Ok(()) };
    let rest = &header[at..];
    let (Some(open), Some(close)) = (rest.iter().position(|&b| b == b'('), rest.iter().position(|&b| b == b')')) else { return Ok(()) };
    if close < open {
        return Ok(());
    }
    let dims = String::from_utf8_lossy(&rest[open + 1..close]).into_owned();
    let mut product = Some(1u64);
    for d in dims.split(',').map(str::trim).filter(|d| !d.is_empty()) {
        let Ok(d) = d.parse::<u64>() else { return Ok(()) };
        // Zero sides too: npyz's strides multiply the sides on either side of one.
        product = product.and_then(|p| p.checked_mul(d.max(1)));
    }
    match product {
        Some(_) => Ok(()),
        None => Err(format!("shape ({}): its sides multiply past 2^64", shorten(dims.trim()))),
    }
}
