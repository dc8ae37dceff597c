//! Linear layers, `y = x·Wᵀ + b` for `x` `[B, in]`, `W` `[out, in]` (MODEL.md's layout),
//! `b` `[out]` (optional), with the backward `dx = dy·W`, `dW = dyᵀ·x`, `db = Σ_b dy`;
//! and the batched product `C[z] = A[z]·B[z]` (`[Z, M, K]·[Z, K, N]`, e.g. the feature
//! transform's `W_{t,n}·[P_in(F); x_n]` for every view pair at once).
//!
//! All products are one kernel, `matmul` (64×64 tiles, 4×4 register blocks), which
//! reads its operands through strides, so the transposes of the backward cost nothing.
//! `db` is a column sum (`linear_backward_bias`). Precision: `Tolerance::DOT` on
//! the normalised error |got − want| / Σ|terms|.
//!
//! On the tape: [`linear_var`], and [`matmul_var`], the strided product whose operands
//! may each be transposed and broadcast over the batch (see [`matmul_var`] for how
//! their gradients are laid out).

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Error, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::expect_dims;

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// Output tile of a `matmul` workgroup: 64 columns (TILE in kernels/matmul.comp) by
/// 64 rows, or 32 rows in the `_m32` variants, used for products of at most 32 rows.
const TILE: usize = 64;
const SMALL_TILE_ROWS: usize = 32;

/// Element strides of a matrix operand: `(batch, row, column)`.
#[derive(Clone, Copy, Debug)]
pub struct Strides {
    pub batch: usize,
    pub row: usize,
    pub col: usize,
}

impl Strides {
    /// A row-major `rows × cols` matrix, batches one after another.
    pub fn row_major(rows: usize, cols: usize) -> Strides {
        Strides { batch: rows * cols, row: cols, col: 1 }
    }
    /// The transpose of a row-major `cols × rows` matrix, read as `rows × cols`.
    pub fn transposed(rows: usize, cols: usize) -> Strides {
        Strides { batch: rows * cols, row: 1, col: rows }
    }
    fn at(&self, z: usize, i: usize, j: usize) -> usize {
        z * self.batch + i * self.row + j * self.col
    }
}

/// Sizes of a batched product: `batches` of `(m × k)·(k × n)`.
#[derive(Clone, Copy, Debug)]
pub struct Dims {
    pub batches: usize,
    pub m: usize,
    pub n: usize,
    pub k: usize,
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for MATMUL_BIAS, MATMUL_BIAS_M32, MATMUL_PLAIN, MATMUL_PLAIN_M32 {
        m: u32,
        n: u32,
        k: u32,
        a_batch: u32,
        a_row: u32,
        a_col: u32,
        b_batch: u32,
        b_row: u32,
        b_col: u32,
        k_begin: u32,
        k_end: u32,
        resume: u32,
    }
}

/// Most of K one `matmul` dispatch covers: llvmpipe ends every loop of an invocation
/// after 65535 iterations in all (kernels/include/common.glsl), and a K-tile of 16 costs
/// 11 of them (the tile loop and the two staging loops), so a longer K is split into
/// ranges (4096 tiles, ~45k iterations), each resuming from the partial sums in C.
const K_RANGE: usize = 65536;
/// Most rows one `linear_backward_bias` dispatch adds (18 loop iterations a block of
/// 16, so ~37k), for the same reason.
const BIAS_ROW_RANGE: usize = 32768;
/// `c[z] = A[z]·B[z] (+ bias per column)`, `c` row-major `[batches, m, n]`, operands
/// read through their strides (checked to stay inside their tensors).
#[allow(clippy::too_many_arguments)]
pub fn matmul_strided(
    rec: &mut Recorder<'_>,
    d: Dims,
    a: &Tensor,
    sa: Strides,
    b: &Tensor,
    sb: Strides,
    bias: Option<&Tensor>,
    c: &Tensor,
) -> Result<()> {
    let op = "matmul";
    for t in [a, b, c] {
        t.expect_dtype(op, DType::F32)?;
    }
    if d.batches == 0 || d.m == 0 || d.n == 0 || d.k == 0 {
        return Err(Error::InvalidArgument(format!("{op}: sizes must be positive, got {d:?}")));
    }
    for (name, t, s, rows, cols) in [("A", a, sa, d.m, d.k), ("B", b, sb, d.k, d.n)] {
        let last = s.at(d.batches - 1, rows - 1, cols - 1);
        if last >= t.numel() {
            return Err(mismatch(op, &format!("extent of {name} ({} matrices of {rows}×{cols}, strides {s:?})", d.batches), format!("within its {} elements", t.numel()), last + 1));
        }
    }
    if c.numel() != d.batches * d.m * d.n {
        return Err(mismatch(op, "number of elements of C", d.batches * d.m * d.n, c.numel()));
    }
    let mut push = Push {
        m: d.m as u32,
        n: d.n as u32,
        k: d.k as u32,
        a_batch: sa.batch as u32,
        a_row: sa.row as u32,
        a_col: sa.col as u32,
        b_batch: sb.batch as u32,
        b_row: sb.row as u32,
        b_col: sb.col as u32,
        k_begin: 0,
        k_end: 0,
        resume: 0,
    };
    let small = d.m <= SMALL_TILE_ROWS;
    let rows = if small { SMALL_TILE_ROWS } else { TILE };
    let groups = [d.n.div_ceil(TILE) as u32, d.m.div_ceil(rows) as u32, d.batches as u32];
    if let Some(bias) = bias {
        bias.expect_dtype(op, DType::F32)?;
        if bias.numel() != d.n {
            return Err(mismatch(op, "number of elements of bias", d.n, bias.numel()));
        }
    }
    let plain = if small { ids::MATMUL_PLAIN_M32 } else { ids::MATMUL_PLAIN };
    for k_begin in (0..d.k).step_by(K_RANGE) {
        push.k_begin = k_begin as u32;
        push.k_end = (k_begin + K_RANGE).min(d.k) as u32;
        push.resume = u32::from(k_begin > 0);
        // The bias is added once, by the last range.
        match bias {
            Some(bias) if k_begin + K_RANGE >= d.k => {
                let kernel = if small { ids::MATMUL_BIAS_M32 } else { ids::MATMUL_BIAS };
                rec.dispatch(kernel, &[a, b, bias, c], bytemuck::bytes_of(&push), groups)?;
            }
            _ => rec.dispatch(plain, &[a, b, c], bytemuck::bytes_of(&push), groups)?,
        }
    }
    Ok(())
}

/// `(B, in, out)` of a linear layer, checking `x` `[B, in]`, `weight` `[out, in]`.
fn linear_dims(op: &str, x: &Tensor, weight: &Tensor) -> Result<(usize, usize, usize)> {
    let &[batch, inputs] = x.dims() else {
        return Err(mismatch(op, "shape of x", "[B, in]", x.shape()));
    };
    let &[outputs, w_in] = weight.dims() else {
        return Err(mismatch(op, "shape of weight", "[out, in]", weight.shape()));
    };
    if w_in != inputs {
        return Err(mismatch(op, "shape of weight", format!("[out, {inputs}] (in = columns of x)"), weight.shape()));
    }
    Ok((batch, inputs, outputs))
}

/// `y = x·Wᵀ (+ b)`: `x` `[B, in]`, `weight` `[out, in]`, `bias` `[out]`, `y` `[B, out]`.
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, y: &Tensor) -> Result<()> {
    let (batch, inputs, outputs) = linear_dims("linear", x, weight)?;
    if let Some(b) = bias {
        expect_dims("linear", "bias", b, &[outputs])?;
    }
    expect_dims("linear", "y", y, &[batch, outputs])?;
    let d = Dims { batches: 1, m: batch, n: outputs, k: inputs };
    matmul_strided(rec, d, x, Strides::row_major(batch, inputs), weight, Strides::transposed(inputs, outputs), bias, y)
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let (batch, _, outputs) = linear_dims("linear", x, weight)?;
    let y = rec.tensor(&[batch, outputs], DType::F32)?;
    forward_into(rec, x, weight, bias, &y)?;
    Ok(y)
}

/// Gradients of a linear layer's inputs; `dbias` where the layer has a bias.
pub struct LinearGrads {
    pub dx: Tensor,
    pub dweight: Tensor,
    pub dbias: Option<Tensor>,
}

/// `dx = dy·W`, `dW = dyᵀ·x`, `db = Σ_b dy` from the forward's `x`, `weight` and `dy` `[B, out]`.
pub fn backward_into(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, dy: &Tensor, grads: &LinearGrads) -> Result<()> {
    let op = "linear_backward";
    let (batch, inputs, outputs) = linear_dims(op, x, weight)?;
    expect_dims(op, "dy", dy, &[batch, outputs])?;
    expect_dims(op, "dx", &grads.dx, &[batch, inputs])?;
    expect_dims(op, "dweight", &grads.dweight, &[outputs, inputs])?;
    let dx = Dims { batches: 1, m: batch, n: inputs, k: outputs };
    matmul_strided(rec, dx, dy, Strides::row_major(batch, outputs), weight, Strides::row_major(outputs, inputs), None, &grads.dx)?;
    let dw = Dims { batches: 1, m: outputs, n: inputs, k: batch };
    matmul_strided(rec, dw, dy, Strides::transposed(outputs, batch), x, Strides::row_major(batch, inputs), None, &grads.dweight)?;
    if let Some(db) = &grads.dbias {
        expect_dims(op, "dbias", db, &[outputs])?;
        column_sums_into(rec, dy, batch, outputs, db)?;
    }
    Ok(())
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct BiasPush for LINEAR_BACKWARD_BIAS {
        rows: u32,
        columns: u32,
        row_begin: u32,
        row_end: u32,
        resume: u32,
    }
}

/// `db[j] = Σ_b dy[b, j]` over `rows` rows of `columns` (`linear_backward_bias`, in
/// ranges of [`BIAS_ROW_RANGE`] rows, in order): the bias gradients.
fn column_sums_into(rec: &mut Recorder<'_>, dy: &Tensor, rows: usize, columns: usize, db: &Tensor) -> Result<()> {
    for begin in (0..rows).step_by(BIAS_ROW_RANGE) {
        let push = BiasPush {
            rows: rows as u32,
            columns: columns as u32,
            row_begin: begin as u32,
            row_end: (begin + BIAS_ROW_RANGE).min(rows) as u32,
            resume: u32::from(begin > 0),
        };
        super::elementwise(rec, ids::LINEAR_BACKWARD_BIAS, &[dy, db], bytemuck::bytes_of(&push), columns as u32)?;
    }
    Ok(())
}

/// The allocating form of [`backward_into`]; `with_bias` asks for `dbias`.
pub fn backward(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, dy: &Tensor, with_bias: bool) -> Result<LinearGrads> {
    let (batch, inputs, outputs) = linear_dims("linear_backward", x, weight)?;
    let grads = LinearGrads {
        dx: rec.tensor(&[batch, inputs], DType::F32)?,
        dweight: rec.tensor(&[outputs, inputs], DType::F32)?,
        dbias: if with_bias { Some(rec.tensor(&[outputs], DType::F32)?) } else { None },
    };
    backward_into(rec, x, weight, dy, &grads)?;
    Ok(grads)
}

/// Backward of a linear layer: all of [`backward`], the gradients not needed dropped.
struct LinearBackward {
    x: Tensor,
    weight: Tensor,
    with_bias: bool,
}

impl Backward for LinearBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let g = backward(rec, &self.x, &self.weight, dy, self.with_bias)?;
        let mut grads = vec![needs[0].then_some(g.dx), needs[1].then_some(g.dweight)];
        if self.with_bias {
            grads.push(g.dbias.filter(|_| needs[2]));
        }
        Ok(grads)
    }
}

/// `y = x·Wᵀ (+ b)` on the tape (x `[B, in]`, weight `[out, in]`, bias `[out]`).
pub fn linear_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, weight: &Var, bias: Option<&Var>) -> Result<Var> {
    let y = forward(rec, x.value(), weight.value(), bias.map(Var::value))?;
    let mut inputs = vec![x, weight];
    inputs.extend(bias);
    Ok(tape.record(&inputs, y, || LinearBackward { x: x.value().clone(), weight: weight.value().clone(), with_bias: bias.is_some() }))
}

/// How [`matmul_var`] reads an operand: row-major (column stride 1) or transposed (row
/// stride 1), batched or broadcast (batch stride 0 with more than one batch). Its
/// gradient is that of the matrix as it lies in memory, `mem_rows × mem_cols` with
/// rows `mem_row` apart and matrices `batch` apart (the transpose's, if transposed).
#[derive(Clone, Copy, Debug)]
struct Layout {
    transposed: bool,
    broadcast: bool,
    mem_rows: usize,
    mem_cols: usize,
    mem_row: usize,
    batch: usize,
}

impl Layout {
    /// The layout of operand `name`, `rows × cols` per batch, or an error if its
    /// strides are neither of the supported layouts or its matrices overlap.
    fn of(op: &str, name: &str, s: Strides, rows: usize, cols: usize, batches: usize) -> Result<Layout> {
        let row_major = s.col == 1 && (rows == 1 || s.row >= cols);
        let transposed = !row_major && s.row == 1 && (cols == 1 || s.col >= rows);
        if !row_major && !transposed {
            return Err(mismatch(
                op,
                &format!("strides of {name} ({rows}×{cols})"),
                format!("row-major (col 1, row ≥ {cols}) or transposed (row 1, col ≥ {rows})"),
                format!("{s:?}"),
            ));
        }
        let (mem_rows, mem_cols, mem_row) = if transposed { (cols, rows, s.col) } else { (rows, cols, s.row) };
        let footprint = (mem_rows - 1) * mem_row + mem_cols;
        if batches > 1 && s.batch != 0 && s.batch < footprint {
            return Err(mismatch(op, &format!("batch stride of {name}"), format!("0 (broadcast) or at least {footprint} (matrices apart)"), s.batch));
        }
        Ok(Layout { transposed, broadcast: batches > 1 && s.batch == 0, mem_rows, mem_cols, mem_row, batch: s.batch })
    }
}

/// One side of a product: a tensor read through strides.
type Operand<'a> = (&'a Tensor, Strides);

/// The gradient of an operand of tensor `t` read through `layout`, shaped like `t`:
/// the product `lhs·rhs` of `d` (the gradient of the matrix in memory, one per z),
/// summed over z in order where the operand is broadcast, placed at the operand's
/// strides with zeros in the elements the product does not read.
fn operand_grad(rec: &mut Recorder<'_>, t: &Tensor, layout: Layout, d: Dims, lhs: Operand<'_>, rhs: Operand<'_>) -> Result<Tensor> {
    let (rows, cols) = (layout.mem_rows, layout.mem_cols);
    let per = rows * cols;
    let mut dense = rec.tensor(&[d.batches, rows, cols], DType::F32)?;
    matmul_strided(rec, d, lhs.0, lhs.1, rhs.0, rhs.1, None, &dense)?;
    if layout.broadcast {
        super::loop_budget("matmul_backward", || format!("batches = {} of a broadcast operand", d.batches), d.batches + 1)?;
        let sum = rec.tensor(&[rows, cols], DType::F32)?;
        super::sum_chunks(rec, &dense, &sum, per, d.batches)?;
        dense = sum;
    }
    let batches = dense.numel() / per;
    let tight = layout.mem_row == cols && (batches == 1 || layout.batch == per);
    if tight && t.numel() == dense.numel() {
        return dense.reshape(t.dims());
    }
    let grad = rec.tensor(t.dims(), DType::F32)?;
    super::fill::fill(rec, &grad, 0.0)?;
    let rows_of = |z: usize, count: usize| super::concat::Blocks {
        rows: count,
        block: cols,
        src_offset: z * per,
        src_stride: cols,
        dst_offset: z * layout.batch,
        dst_stride: layout.mem_row,
    };
    if batches == 1 || layout.batch == rows * layout.mem_row {
        // The rows of all matrices are equally far apart: one copy.
        super::concat::copy_blocks(rec, &dense, &grad, rows_of(0, batches * rows))?;
    } else {
        for z in 0..batches {
            super::concat::copy_blocks(rec, &dense, &grad, rows_of(z, rows))?;
        }
    }
    Ok(grad)
}

/// Backward of [`matmul_var`].
struct MatmulBackward {
    d: Dims,
    a: Tensor,
    sa: Strides,
    la: Layout,
    b: Tensor,
    sb: Strides,
    lb: Layout,
    bias_dims: Option<Vec<usize>>,
}

/// The strides of the transpose of a matrix read through `s`.
fn swapped(s: Strides) -> Strides {
    Strides { batch: s.batch, row: s.col, col: s.row }
}

impl Backward for MatmulBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dc: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let Dims { batches: z, m, n, k } = self.d;
        let (a, b) = ((&self.a, self.sa), (&self.b, self.sb));
        let dc_rows = (dc, Strides::row_major(m, n));
        let dc_t = (dc, Strides::transposed(n, m));
        // dA = dC·Bᵀ (m×k); transposed, dAᵀ = B·dCᵀ (k×m).
        let da = if !needs[0] {
            None
        } else if self.la.transposed {
            Some(operand_grad(rec, &self.a, self.la, Dims { batches: z, m: k, n: m, k: n }, b, dc_t)?)
        } else {
            Some(operand_grad(rec, &self.a, self.la, Dims { batches: z, m, n: k, k: n }, dc_rows, (b.0, swapped(b.1)))?)
        };
        // dB = Aᵀ·dC (k×n); transposed, dBᵀ = dCᵀ·A (n×k).
        let db = if !needs[1] {
            None
        } else if self.lb.transposed {
            Some(operand_grad(rec, &self.b, self.lb, Dims { batches: z, m: n, n: k, k: m }, dc_t, a)?)
        } else {
            Some(operand_grad(rec, &self.b, self.lb, Dims { batches: z, m: k, n, k: m }, (a.0, swapped(a.1)), dc_rows)?)
        };
        let mut grads = vec![da, db];
        if let Some(dims) = &self.bias_dims {
            grads.push(if needs[2] {
                // Column sums over every z and row of dC.
                let dbias = rec.tensor(dims, DType::F32)?;
                column_sums_into(rec, dc, z * m, n, &dbias)?;
                Some(dbias)
            } else {
                None
            });
        }
        Ok(grads)
    }
}

/// `C[z] = A[z]·B[z] (+ bias[j] per column j)` on the tape, `C` row-major
/// `[d.batches, d.m, d.n]` ([`matmul_strided`]). Each operand is read through its
/// strides, either row-major (`col` 1, `row` ≥ its columns: a matrix inside a wider
/// one) or transposed (`row` 1, `col` ≥ its rows), and either batched (matrices at
/// least a matrix apart) or broadcast (`batch` 0: the same matrix for every z); other
/// strides are refused. Each operand's gradient is shaped like its tensor: element e
/// is d loss / d (element e), summed over z for a broadcast operand (in order:
/// deterministic), zero where the product does not read. `bias` has `d.n` elements.
#[allow(clippy::too_many_arguments)]
pub fn matmul_var(tape: &mut Tape, rec: &mut Recorder<'_>, d: Dims, a: &Var, sa: Strides, b: &Var, sb: Strides, bias: Option<&Var>) -> Result<Var> {
    let op = "matmul";
    if d.batches == 0 || d.m == 0 || d.n == 0 || d.k == 0 {
        return Err(Error::InvalidArgument(format!("{op}: sizes must be positive, got {d:?}")));
    }
    let la = Layout::of(op, "A", sa, d.m, d.k, d.batches)?;
    let lb = Layout::of(op, "B", sb, d.k, d.n, d.batches)?;
    let c = rec.tensor(&[d.batches, d.m, d.n], DType::F32)?;
    matmul_strided(rec, d, a.value(), sa, b.value(), sb, bias.map(Var::value), &c)?;
    let mut inputs = vec![a, b];
    inputs.extend(bias);
    Ok(tape.record(&inputs, c, || MatmulBackward {
        d,
        a: a.value().clone(),
        sa,
        la,
        b: b.value().clone(),
        sb,
        lb,
        bias_dims: bias.map(|v| v.value().dims().to_vec()),
    }))
}

/// `(Z, M, K, N)` of a batched product of `a` `[Z, M, K]` and `b` `[Z, K, N]`.
fn batched_dims(a: &Tensor, b: &Tensor) -> Result<Dims> {
    let op = "matmul_batched";
    let &[z, m, k] = a.dims() else {
        return Err(mismatch(op, "shape of A", "[Z, M, K]", a.shape()));
    };
    let &[zb, kb, n] = b.dims() else {
        return Err(mismatch(op, "shape of B", "[Z, K, N]", b.shape()));
    };
    if (zb, kb) != (z, k) {
        return Err(mismatch(op, "shape of B", format!("[{z}, {k}, N] (Z and K of A)"), b.shape()));
    }
    Ok(Dims { batches: z, m, n, k })
}

/// `c[z] = a[z]·b[z]` for `a` `[Z, M, K]`, `b` `[Z, K, N]`, `c` `[Z, M, N]`.
pub fn matmul_batched_into(rec: &mut Recorder<'_>, a: &Tensor, b: &Tensor, c: &Tensor) -> Result<()> {
    let d = batched_dims(a, b)?;
    expect_dims("matmul_batched", "C", c, &[d.batches, d.m, d.n])?;
    matmul_strided(rec, d, a, Strides::row_major(d.m, d.k), b, Strides::row_major(d.k, d.n), None, c)
}

pub fn matmul_batched(rec: &mut Recorder<'_>, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let d = batched_dims(a, b)?;
    let c = rec.tensor(&[d.batches, d.m, d.n], DType::F32)?;
    matmul_batched_into(rec, a, b, &c)?;
    Ok(c)
}

// ---------------------------------------------------------------- f64 reference

/// Elements `indices` of the row-major `[batches, m, n]` product (with `bias` per
/// column), and the sum of the magnitudes of each one's terms.
#[allow(clippy::too_many_arguments)]
pub fn reference_matmul(
    d: Dims,
    a: &[f64],
    sa: Strides,
    b: &[f64],
    sb: Strides,
    bias: Option<&[f64]>,
    indices: &[usize],
) -> (Vec<f64>, Vec<f64>) {
    indices
        .iter()
        .map(|&e| {
            let (z, i, j) = (e / (d.m * d.n), (e / d.n) % d.m, e % d.n);
            let mut value = bias.map_or(0.0, |b| b[j]);
            let mut terms = value.abs();
            for k in 0..d.k {
                let t = a[sa.at(z, i, k)] * b[sb.at(z, k, j)];
                value += t;
                terms += t.abs();
            }
            (value, terms)
        })
        .unzip()
}

/// All of `0..n` if it is small, else a fixed spread-out sample of 2000 indices.
pub fn sample_indices(n: usize) -> Vec<usize> {
    const SAMPLE: usize = 2000;
    if n <= 4 * SAMPLE {
        return (0..n).collect();
    }
    (0..SAMPLE).map(|i| (i as u64 * 2_654_435_761 % n as u64) as usize).collect()
}

/// `y` of a linear layer at `indices`, with each element's Σ|terms|.
pub fn reference(x: &[f64], weight: &[f64], bias: Option<&[f64]>, batch: usize, inputs: usize, indices: &[usize]) -> (Vec<f64>, Vec<f64>) {
    let outputs = weight.len() / inputs;
    let d = Dims { batches: 1, m: batch, n: outputs, k: inputs };
    reference_matmul(d, x, Strides::row_major(batch, inputs), weight, Strides::transposed(inputs, outputs), bias, indices)
}

/// `[dx; dweight; dbias]` (all elements, dbias where `with_bias`) and their Σ|terms|.
pub fn reference_backward(x: &[f64], weight: &[f64], dy: &[f64], batch: usize, inputs: usize, with_bias: bool) -> (Vec<f64>, Vec<f64>) {
    let outputs = weight.len() / inputs;
    let (mut want, mut scale) = reference_matmul(
        Dims { batches: 1, m: batch, n: inputs, k: outputs },
        dy,
        Strides::row_major(batch, outputs),
        weight,
        Strides::row_major(outputs, inputs),
        None,
        &(0..batch * inputs).collect::<Vec<_>>(),
    );
    let (dw, dw_scale) = reference_matmul(
        Dims { batches: 1, m: outputs, n: inputs, k: batch },
        dy,
        Strides::transposed(outputs, batch),
        x,
        Strides::row_major(batch, inputs),
        None,
        &(0..outputs * inputs).collect::<Vec<_>>(),
    );
    want.extend(dw);
    scale.extend(dw_scale);
    if with_bias {
        for j in 0..outputs {
            want.push((0..batch).map(|b| dy[b * outputs + j]).sum());
            scale.push((0..batch).map(|b| dy[b * outputs + j].abs()).sum());
        }
    }
    (want, scale)
}
