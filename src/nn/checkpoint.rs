//! Checkpoints as safetensors files (format `mvrefine-checkpoint-1`): every parameter
//! under its dotted name (so the weights load in Python's `safetensors` under the same
//! names), the optimiser's Adam moments (if saved) under `optimizer.m.<name>` and
//! `optimizer.v.<name>`, and in the metadata the step and the training config as JSON.
//! Written to a temporary file, then renamed, so a crash never leaves a half-written
//! checkpoint; on load, names, shapes and dtypes are checked against the model's
//! parameters.

use super::optim::Moments;
use super::params::Parameters;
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

/// Which Adam moments a checkpoint holds beside the weights.
#[derive(Clone, Copy)]
pub enum SavedMoments<'a> {
    /// None: the weights alone, a third of the size, for shipping and inference
    /// ([`load`] then leaves the optimiser's moments as they are: training would
    /// restart Adam's estimates).
    None,
    /// Zero moments, a fresh optimiser's (what `mvrefine init` writes: a checkpoint that
    /// training resumes as a fresh start).
    Zero,
    /// An optimiser's moments.
    Of(&'a Moments),
}

fn file_error(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::file(path, message)
}

/// The names of the tensors a checkpoint holds for the parameter `name`.
fn entry_names(name: &str, moments: bool) -> Vec<String> {
    let mut out = vec![name.to_string()];
    if moments {
        out.extend([format!("optimizer.m.{name}"), format!("optimizer.v.{name}")]);
    }
    out
}

/// Writes `params` (and `moments`), `step` and `config` to `path` atomically.
pub fn save(path: &Path, params: &Parameters, moments: SavedMoments<'_>, step: u64, config: &serde_json::Value) -> Result<()> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for p in params.iter() {
        let value: Vec<u8> = bytemuck::cast_slice(&p.value.download_f32()?).to_vec();
        // Each parameter's value, then (with moments) Adam's m and v.
        let data = match moments {
            SavedMoments::None => vec![value],
            SavedMoments::Zero => {
                let zeros = vec![0u8; value.len()];
                vec![value, zeros.clone(), zeros]
            }
            SavedMoments::Of(moments) => {
                let moment = moments.get(&p.name).ok_or_else(|| Error::Internal(format!("checkpoint: the optimizer has no moments for parameter {}", p.name)))?;
                vec![value, bytemuck::cast_slice(&moment.m.download_f32()?).to_vec(), bytemuck::cast_slice(&moment.v.download_f32()?).to_vec()]
            }
        };
        let names = entry_names(&p.name, data.len() > 1);
        owned.extend(names.into_iter().zip(data).map(|(name, bytes)| (name, p.value.dims().to_vec(), bytes)));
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

/// Loads `path` into `params` and, where the file has moments and `moments` is given,
/// into `moments`, after checking that it holds exactly the tensors `params` needs,
/// with the same shapes and dtype. A file without any moment (saved with
/// [`SavedMoments::None`]) leaves `moments` as they are (zero for a new optimiser).
pub fn load(path: &Path, params: &Parameters, moments: Option<&Moments>) -> Result<CheckpointInfo> {
    let bytes = crate::files::read_bytes(path, "checkpoint")?;
    let shapes: Vec<(String, Vec<usize>)> = params.iter().map(|p| (p.name.clone(), p.value.dims().to_vec())).collect();
    let (info, data) = read_tensors(path, &bytes, &shapes)?;
    let with_moments = data.len() > shapes.len();
    // Everything is checked before anything is written, so a bad file leaves the model as it was.
    let mut targets = Vec::with_capacity(data.len());
    for p in params.iter() {
        targets.push(Some(&p.value));
        if with_moments {
            let moment = moments.map(|m| m.get(&p.name).ok_or_else(|| Error::Internal(format!("checkpoint: the optimizer has no moments for parameter {}", p.name)))).transpose()?;
            targets.extend([moment.map(|m| &m.m), moment.map(|m| &m.v)]);
        }
    }
    for (tensor, data) in targets.into_iter().zip(data) {
        if let Some(tensor) = tensor {
            tensor.upload_f32(&bytemuck::pod_collect_to_vec::<u8, f32>(data))?;
        }
    }
    Ok(info)
}

/// The host side of [`load`]: checks the safetensors `bytes` (read from `path`) against
/// the parameters' `(name, shape)`s and returns the step, the config and each tensor's
/// data in the parameters' order (each value, then m and v where the file has moments).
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
