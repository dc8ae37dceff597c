//! Fill a tensor with one value (f32 or u32).

use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for FILL {
        n: u32,
        value_bits: u32,
        offset: u32,
    }
}

/// `t[i] = value` for an f32 tensor.
pub fn fill(rec: &mut Recorder<'_>, t: &Tensor, value: f32) -> Result<()> {
    t.expect_dtype("fill", DType::F32)?;
    fill_bits(rec, t, value.to_bits())
}

/// `t[i] = value` for a u32 tensor.
pub fn fill_u32(rec: &mut Recorder<'_>, t: &Tensor, value: u32) -> Result<()> {
    t.expect_dtype("fill_u32", DType::U32)?;
    fill_bits(rec, t, value)
}

fn fill_bits(rec: &mut Recorder<'_>, t: &Tensor, value_bits: u32) -> Result<()> {
    fill_range_bits(rec, t, 0, t.numel(), value_bits)
}

/// `t[offset..offset + n] = value` for an f32 or u32 tensor (`value` as raw bits:
/// `f32::to_bits` or the u32 itself).
pub fn fill_range_bits(rec: &mut Recorder<'_>, t: &Tensor, offset: usize, n: usize, value_bits: u32) -> Result<()> {
    if offset + n > t.numel() {
        return Err(crate::error::mismatch("fill", "range", format!("within {} elements", t.numel()), format!("{n} from {offset}")));
    }
    let push = Push { n: n as u32, value_bits, offset: offset as u32 };
    super::elementwise(rec, ids::FILL, &[t], bytemuck::bytes_of(&push), push.n)
}

/// The reference: every element equals the value.
pub fn reference(n: usize, value: f64) -> Vec<f64> {
    vec![value; n]
}
