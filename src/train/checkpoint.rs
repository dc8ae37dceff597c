//! Checkpoints as safetensors files: every parameter under its dotted name (so the
//! weights load in Python's `safetensors` under the same names), Adam's moments under
//! `optimizer.m.<name>` and `optimizer.v.<name>`, and in the metadata the step and the
//! training config as JSON. Written to a temporary file, then renamed, so a crash
//! never leaves a half-written checkpoint; on load, names, shapes and dtypes are
//! checked against the model's parameters.

use super::params::{Parameter, Parameters};
use crate::tensor::Tensor;
use crate::error::{shorten, Error, Result};
use crate::files::excerpt_list;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use std::collections::HashMap;
use std::path::Path;

pub const FORMAT: &str = "mvrefine-checkpoint-1";

/// What a checkpoint holds besides the tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointInfo {
    pub step: u64,
    pub config: serde_json::Value,
}

fn file_error(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::file(path, message)
}

/// Writes `params` (values and moments), `step` and `config` to `path` atomically.
pub fn save(path: &Path, params: &Parameters, step: u64, config: &serde_json::Value) -> Result<()> {
    write(path, params, step, config, true)
}

/// [`save`] without Adam's moments: a third of the size, for shipping and inference
/// ([`load`] reads it with zero moments; training would restart Adam's estimates).
pub fn save_weights(path: &Path, params: &Parameters, step: u64, config: &serde_json::Value) -> Result<()> {
    write(path, params, step, config, false)
}

/// The tensors of `p` a checkpoint holds: its value, then (with moments) Adam's m and v.
fn entries(p: &Parameter, moments: bool) -> Vec<(String, &Tensor)> {
    entry_names(&p.name, moments).into_iter().zip([&p.value, &p.m, &p.v]).collect()
}

/// The names of the tensors a checkpoint holds for the parameter `name`.
fn entry_names(name: &str, moments: bool) -> Vec<String> {
    let mut out = vec![name.to_string()];
    if moments {
        out.extend([format!("optimizer.m.{name}"), format!("optimizer.v.{name}")]);
    }
    out
}

fn write(path: &Path, params: &Parameters, step: u64, config: &serde_json::Value, moments: bool) -> Result<()> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for p in params.iter() {
        for (name, tensor) in entries(p, moments) {
            owned.push((name, tensor.dims().to_vec(), bytemuck::cast_slice(&tensor.download_f32()?).to_vec()));
        }
    }
    let views = owned
        .iter()
        .map(|(name, dims, bytes)| {
            TensorView::new(Dtype::F32, dims.clone(), bytes).map(|v| (name.as_str(), v)).map_err(|e| file_error(path, format!("tensor {name}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let metadata = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("step".to_string(), step.to_string()),
        ("config".to_string(), config.to_string()),
    ]);
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(|e| file_error(path, format!("cannot serialise: {e}")))?;
    write_atomically(path, &bytes)
}

pub use crate::files::write_atomically;

/// A metadata value for a message: a string as it is, cut to 80 characters.
fn shown(value: Option<&serde_json::Value>) -> String {
    match value {
        None => "nothing".into(),
        Some(serde_json::Value::String(s)) => crate::files::excerpt(s),
        Some(other) => crate::files::excerpt(&other.to_string()),
    }
}

/// The `config` metadata of a checkpoint, read from its header alone (to know which
/// model to build before loading its tensors).
pub fn read_config(path: &Path) -> Result<serde_json::Value> {
    use std::io::Read;
    let mut file = crate::files::open(path, "checkpoint")?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|_| file_error(path, "not a safetensors file: shorter than its 8-byte header length"))?;
    let len = u64::from_le_bytes(len);
    let size = file.metadata().map(|m| m.len()).unwrap_or(0);
    if len > 100_000_000 || len + 8 > size {
        return Err(file_error(path, format!("not a safetensors file: header length {len} in a file of {size} bytes")));
    }
    let mut header = vec![0u8; len as usize];
    file.read_exact(&mut header).map_err(|e| file_error(path, format!("cannot read the header: {e}")))?;
    let header: serde_json::Value = serde_json::from_slice(&header).map_err(|e| file_error(path, format!("the header is not JSON: {}", shorten(e))))?;
    let metadata = header.get("__metadata__").ok_or_else(|| file_error(path, "no metadata: not an mvrefine checkpoint"))?;
    if metadata.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
        return Err(file_error(path, format!("metadata field `format`: expected {FORMAT:?}, got {}", shown(metadata.get("format")))));
    }
    let config = metadata.get("config").and_then(|c| c.as_str()).ok_or_else(|| file_error(path, "metadata field `config` is missing"))?;
    serde_json::from_str(config).map_err(|e| file_error(path, format!("metadata field `config`: not JSON: {}", shorten(e))))
}

/// Loads `path` into `params` (values and moments), after checking that it holds
/// exactly the tensors `params` needs, with the same shapes and dtype. A file without
/// any moment (from [`save_weights`]) leaves the moments as they are (zero after init).
pub fn load(path: &Path, params: &Parameters) -> Result<CheckpointInfo> {
    let bytes = crate::files::read_bytes(path, "checkpoint")?;
    let shapes: Vec<(String, Vec<usize>)> = params.iter().map(|p| (p.name.clone(), p.value.dims().to_vec())).collect();
    let (info, data) = read_tensors(path, &bytes, &shapes)?;
    // Everything is checked before anything is written, so a bad file leaves the model as it was.
    let moments = data.len() > shapes.len();
    let tensors = params.iter().flat_map(|p| entries(p, moments));
    for ((_, tensor), data) in tensors.zip(data) {
        tensor.upload_f32(&bytemuck::pod_collect_to_vec::<u8, f32>(data))?;
    }
    Ok(info)
}

/// The host side of [`load`]: checks the safetensors `bytes` (read from `path`) against
/// the parameters' `(name, shape)`s and returns the step, the config and each tensor's
/// data in [`entries`] order (value, then m and v where the file has moments).
pub fn read_tensors<'a>(path: &Path, bytes: &'a [u8], shapes: &[(String, Vec<usize>)]) -> Result<(CheckpointInfo, Vec<&'a [u8]>)> {
    let file = SafeTensors::deserialize(bytes)
        .map_err(|e| file_error(path, format!("not a complete safetensors file (truncated or corrupt?): {e}")))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| file_error(path, format!("unreadable header: {e}")))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    if metadata.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(file_error(path, format!("metadata field `format`: expected {FORMAT:?}, got {}", metadata.get("format").map_or("nothing".into(), |f| crate::files::excerpt(f)))));
    }
    let step = metadata
        .get("step")
        .and_then(|s| s.parse::<u64>().ok())
        .ok_or_else(|| file_error(path, "metadata field `step`: expected a non-negative integer"))?;
    let config = metadata
        .get("config")
        .map(|c| serde_json::from_str(c).map_err(|e| file_error(path, format!("metadata field `config`: not JSON: {}", shorten(e)))))
        .transpose()?
        .unwrap_or(serde_json::Value::Null);
    let moments = file.names().iter().any(|n| n.starts_with("optimizer."));
    let expected: Vec<(String, &[usize])> = shapes
        .iter()
        .flat_map(|(name, dims)| entry_names(name, moments).into_iter().map(move |n| (n, &dims[..])))
        .collect();
    let known: std::collections::HashSet<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
    let mut unknown: Vec<&str> = file.names().into_iter().filter(|n| !known.contains(n)).collect();
    if !unknown.is_empty() {
        unknown.sort();
        return Err(file_error(path, format!("tensors the model does not have: {}", excerpt_list(&unknown))));
    }
    let mut data = Vec::with_capacity(expected.len());
    for (name, dims) in &expected {
        let view = file.tensor(name).map_err(|_| file_error(path, format!("tensor `{name}` is missing")))?;
        if view.dtype() != Dtype::F32 {
            return Err(file_error(path, format!("tensor `{name}`: dtype {:?}, expected F32", view.dtype())));
        }
        if view.shape() != *dims {
            return Err(file_error(path, format!("tensor `{name}`: shape {:?}, expected {dims:?}", view.shape())));
        }
        data.push(view.data());
    }
    Ok((CheckpointInfo { step, config }, data))
}
