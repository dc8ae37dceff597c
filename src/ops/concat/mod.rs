//! Concatenation of NCHW tensors along channels, `[a; b; …]` with a's channels first
//! (MODEL.md), and its backward, the split of a gradient into the parts' shapes. Each
//! part is one dispatch of the strided block copy `concat` (all N views at once), all
//! in the caller's recorder: no host round trip. Bit-exact, for f32 and u32 tensors.
//!
//! On the tape: [`concat_var`] and [`split_var`] (one node with a part per output),
//! and their batch forms along dimension 0, which are the channel ones on tensors
//! reshaped to `[1, N·C, H, W]` (the same memory).

use crate::autograd::{reshape_var, Backward, BackwardMany, Tape, Var};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for CONCAT_QUADS, CONCAT_WORDS {
        total: u32,
        block: u32,
        src_offset: u32,
        src_stride: u32,
        dst_offset: u32,
        dst_stride: u32,
    }
}

/// Checks that `parts` stack into `[N, ΣC, H, W]`; returns that shape.
fn stacked_dims(op: &str, parts: &[&Tensor]) -> Result<[usize; 4]> {
    let Some(first) = parts.first() else {
        return Err(mismatch(op, "number of parts", "at least one part", 0usize));
    };
    let mut channels = 0;
    for (k, part) in parts.iter().enumerate() {
        let &[n, c, h, w] = part.dims() else {
            return Err(mismatch(op, &format!("shape of part {k}"), "[N, C, H, W]", part.shape()));
        };
        let d = first.dims();
        if [n, h, w] != [d[0], d[2], d[3]] {
            return Err(mismatch(op, &format!("N, H, W of part {k}"), format!("{:?} (as part 0)", [d[0], d[2], d[3]]), format!("{:?}", [n, h, w])));
        }
        if part.dtype() != first.dtype() {
            return Err(mismatch(op, &format!("dtype of part {k}"), first.dtype(), part.dtype()));
        }
        channels += c;
    }
    let d = first.dims();
    Ok([d[0], channels, d[2], d[3]])
}

/// A strided block copy (kernels/concat.comp): `rows` rows of `block` elements,
/// `dst[dst_offset + r·dst_stride + i] = src[src_offset + r·src_stride + i]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Blocks {
    pub rows: usize,
    pub block: usize,
    pub src_offset: usize,
    pub src_stride: usize,
    pub dst_offset: usize,
    pub dst_stride: usize,
}

/// Channel `c` of every image of `x` `[N, C, H, W]`, as `[N, 1, H, W]`: one block copy
/// (the network's d_lq, channel 0 of its input), not a split into every part.
pub fn channel(rec: &mut Recorder<'_>, x: &Tensor, c: usize) -> Result<Tensor> {
    let &[n, channels, h, w] = x.dims() else {
        return Err(mismatch("channel", "shape of x", "[N, C, H, W]", x.shape()));
    };
    if c >= channels {
        return Err(mismatch("channel", "channel index", format!("< {channels}"), c));
    }
    let out = rec.tensor(&[n, 1, h, w], x.dtype())?;
    let hw = h * w;
    copy_blocks(rec, x, &out, Blocks { rows: n, block: hw, src_offset: c * hw, src_stride: channels * hw, dst_offset: 0, dst_stride: hw })?;
    Ok(out)
}

/// Records `blocks` from `src` to `dst` (same dtype), checked to stay inside both: the
/// copies of concat and split, and a gradient placed at an operand's strides
/// (`ops::linear::matmul_var`).
pub(crate) fn copy_blocks(rec: &mut Recorder<'_>, src: &Tensor, dst: &Tensor, b: Blocks) -> Result<()> {
    let op = "block copy";
    if src.dtype() != dst.dtype() {
        return Err(mismatch(op, "dtype of dst", src.dtype(), dst.dtype()));
    }
    if b.rows == 0 || b.block == 0 {
        return Ok(());
    }
    for (name, t, offset, stride) in [("src", src, b.src_offset, b.src_stride), ("dst", dst, b.dst_offset, b.dst_stride)] {
        let end = offset + (b.rows - 1) * stride + b.block;
        if end > t.numel() {
            return Err(mismatch(op, &format!("extent of {name} ({b:?})"), format!("within its {} elements", t.numel()), end));
        }
    }
    let total = b.rows * b.block;
    if total > u32::MAX as usize {
        return Err(mismatch(op, "elements copied", "fewer than 2^32", total));
    }
    // Where every block, offset and stride is whole quads, four words an invocation.
    let quads = [b.block, b.src_offset, b.src_stride, b.dst_offset, b.dst_stride].iter().all(|v| v % 4 == 0);
    let (kernel, unit) = if quads { (ids::CONCAT_QUADS, 4) } else { (ids::CONCAT_WORDS, 1) };
    let push = Push {
        total: (total / unit) as u32,
        block: (b.block / unit) as u32,
        src_offset: (b.src_offset / unit) as u32,
        src_stride: (b.src_stride / unit) as u32,
        dst_offset: (b.dst_offset / unit) as u32,
        dst_stride: (b.dst_stride / unit) as u32,
    };
    super::elementwise(rec, kernel, &[src, dst], bytemuck::bytes_of(&push), push.total)
}

/// Records one block copy per part, between the parts and the stacked tensor.
fn copy_parts(rec: &mut Recorder<'_>, op: &str, parts: &[&Tensor], stacked: &Tensor, into_stacked: bool) -> Result<()> {
    let dims = stacked_dims(op, parts)?;
    if stacked.dims() != dims || stacked.dtype() != parts[0].dtype() {
        return Err(mismatch(op, "shape of the stacked tensor", format!("{dims:?} {}", parts[0].dtype()), format!("{} {}", stacked.shape(), stacked.dtype())));
    }
    let hw = dims[2] * dims[3];
    let mut channel = 0;
    for part in parts {
        let block = part.dims()[1] * hw;
        let (part_side, stacked_side) = ((0, block), (channel * hw, dims[1] * hw));
        let ((src_offset, src_stride), (dst_offset, dst_stride)) =
            if into_stacked { (part_side, stacked_side) } else { (stacked_side, part_side) };
        let (src, dst) = if into_stacked { (*part, stacked) } else { (stacked, *part) };
        copy_blocks(rec, src, dst, Blocks { rows: dims[0], block, src_offset, src_stride, dst_offset, dst_stride })?;
        channel += part.dims()[1];
    }
    Ok(())
}

/// `out = [parts[0]; parts[1]; …]` along channels; `out` is `[N, ΣC, H, W]`.
pub fn concat_into(rec: &mut Recorder<'_>, parts: &[&Tensor], out: &Tensor) -> Result<()> {
    copy_parts(rec, "concat", parts, out, true)
}

pub fn concat(rec: &mut Recorder<'_>, parts: &[&Tensor]) -> Result<Tensor> {
    let out = rec.tensor(&stacked_dims("concat", parts)?, parts[0].dtype())?;
    concat_into(rec, parts, &out)?;
    Ok(out)
}

/// The backward of [`concat_into`]: `parts[k]` = its channels of `grad`.
pub fn split_into(rec: &mut Recorder<'_>, grad: &Tensor, parts: &[&Tensor]) -> Result<()> {
    copy_parts(rec, "split", parts, grad, false)
}

/// [`split_into`] into new tensors of `channels[k]` channels each.
pub fn split(rec: &mut Recorder<'_>, grad: &Tensor, channels: &[usize]) -> Result<Vec<Tensor>> {
    let &[n, _, h, w] = grad.dims() else {
        return Err(mismatch("split", "shape of grad", "[N, C, H, W]", grad.shape()));
    };
    let parts = channels.iter().map(|&c| rec.tensor(&[n, c, h, w], grad.dtype())).collect::<Result<Vec<_>>>()?;
    let refs: Vec<&Tensor> = parts.iter().collect();
    split_into(rec, grad, &refs)?;
    Ok(parts)
}

/// Backward of concat: the output gradient split into the parts' channels.
struct ConcatBackward {
    channels: Vec<usize>,
}

impl Backward for ConcatBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let parts = split(rec, dy, &self.channels)?;
        Ok(parts.into_iter().zip(needs).map(|(p, &need)| need.then_some(p)).collect())
    }
}

/// Channel concat of `[N, C_k, H, W]` parts on the tape.
pub fn concat_var(tape: &mut Tape, rec: &mut Recorder<'_>, parts: &[&Var]) -> Result<Var> {
    let tensors: Vec<&Tensor> = parts.iter().map(|v| v.value()).collect();
    let y = concat(rec, &tensors)?;
    Ok(tape.record(parts, y, || ConcatBackward { channels: tensors.iter().map(|t| t.dims()[1]).collect() }))
}

/// Backward of split: the parts' gradients stacked again, zeros for parts whose
/// gradient is absent (they do not lead to the loss).
struct SplitBackward {
    dims: [usize; 4],
    channels: Vec<usize>,
}

impl BackwardMany for SplitBackward {
    fn backward(&self, rec: &mut Recorder<'_>, grads: &[Option<Tensor>], _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let [n, _, h, w] = self.dims;
        let parts = grads
            .iter()
            .zip(&self.channels)
            .map(|(g, &c)| match g {
                Some(g) => Ok(g.clone()),
                None => {
                    let zeros = rec.tensor(&[n, c, h, w], DType::F32)?;
                    super::fill::fill(rec, &zeros, 0.0)?;
                    Ok(zeros)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        let refs: Vec<&Tensor> = parts.iter().collect();
        Ok(vec![Some(concat(rec, &refs)?)])
    }
}

/// Split of `x [N, ΣC, H, W]` into parts of `channels[k]` channels on the tape (the
/// channels must add up to x's).
pub fn split_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, channels: &[usize]) -> Result<Vec<Var>> {
    let op = "split";
    let &[n, c, h, w] = x.value().dims() else {
        return Err(mismatch(op, "shape of x", "[N, C, H, W]", x.value().shape()));
    };
    if channels.is_empty() || channels.contains(&0) || channels.iter().sum::<usize>() != c {
        return Err(mismatch(op, "channels of the parts", format!("one or more, none 0, adding up to {c} (C of x)"), format!("{channels:?}")));
    }
    let parts = split(rec, x.value(), channels)?;
    Ok(tape.record_many(&[x], parts, || SplitBackward { dims: [n, c, h, w], channels: channels.to_vec() }))
}

/// Concat along dimension 0 of parts `[N_k, C, H, W]` (the same C, H, W) on the tape:
/// the channel concat of the parts as `[1, N_k·C, H, W]`, which is the same memory.
pub fn concat_batch_var(tape: &mut Tape, rec: &mut Recorder<'_>, parts: &[&Var]) -> Result<Var> {
    let op = "concat_batch";
    let Some(first) = parts.first() else {
        return Err(mismatch(op, "number of parts", "at least one part", 0usize));
    };
    let &[_, c, h, w] = first.value().dims() else {
        return Err(mismatch(op, "shape of part 0", "[N, C, H, W]", first.value().shape()));
    };
    let mut flat = Vec::with_capacity(parts.len());
    let mut total = 0;
    for (k, part) in parts.iter().enumerate() {
        let t = part.value();
        match *t.dims() {
            [n, ck, hk, wk] if [ck, hk, wk] == [c, h, w] => {
                flat.push(reshape_var(tape, part, &[1, n * c, h, w])?);
                total += n;
            }
            _ => return Err(mismatch(op, &format!("shape of part {k}"), format!("[N, {c}, {h}, {w}] (C, H, W of part 0)"), t.shape())),
        }
    }
    let refs: Vec<&Var> = flat.iter().collect();
    let y = concat_var(tape, rec, &refs)?;
    reshape_var(tape, &y, &[total, c, h, w])
}

/// Split of `x [ΣN_k, C, H, W]` along dimension 0 into parts of `counts[k]` on the tape.
pub fn split_batch_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, counts: &[usize]) -> Result<Vec<Var>> {
    let op = "split_batch";
    let &[n, c, h, w] = x.value().dims() else {
        return Err(mismatch(op, "shape of x", "[N, C, H, W]", x.value().shape()));
    };
    if counts.is_empty() || counts.contains(&0) || counts.iter().sum::<usize>() != n {
        return Err(mismatch(op, "counts of the parts", format!("one or more, none 0, adding up to {n} (N of x)"), format!("{counts:?}")));
    }
    let flat = reshape_var(tape, x, &[1, n * c, h, w])?;
    let channels: Vec<usize> = counts.iter().map(|&k| k * c).collect();
    let parts = split_var(tape, rec, &flat, &channels)?;
    parts.iter().zip(counts).map(|(p, &k)| reshape_var(tape, p, &[k, c, h, w])).collect()
}

/// The reference: parts `(channels, data)` of `n` views of `hw` pixels, stacked.
pub fn reference(parts: &[(usize, &[f64])], n: usize, hw: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for v in 0..n {
        for (c, data) in parts {
            out.extend_from_slice(&data[v * c * hw..(v + 1) * c * hw]);
        }
    }
    out
}

/// The reference split: `grad` (`n` views of ΣC·`hw`) into parts of `channels[k]`
/// channels, returned concatenated part after part.
pub fn reference_split(grad: &[f64], channels: &[usize], n: usize, hw: usize) -> Vec<f64> {
    let total: usize = channels.iter().sum();
    let mut out = Vec::new();
    let mut offset = 0;
    for &c in channels {
        for v in 0..n {
            let start = (v * total + offset) * hw;
            out.extend_from_slice(&grad[start..start + c * hw]);
        }
        offset += c;
    }
    out
}
