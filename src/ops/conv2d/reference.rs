//! f64 references of the conv and its gradients: each returns an element and the sum of
//! the magnitudes of its terms (the scale of the normalised error measure).

use super::{Conv2dParams, Conv2dShape};

/// The input coordinate that output coordinate `o` reads through tap `k`, if inside.
fn input_coord(o: usize, k: usize, size: usize, p: &Conv2dParams) -> Option<usize> {
    (o * p.stride + k * p.dilation).checked_sub(p.padding).filter(|&i| i < size)
}

/// The output coordinate that reads input coordinate `i` through tap `k`, if any.
fn output_coord(i: usize, k: usize, size: usize, p: &Conv2dParams) -> Option<usize> {
    let t = (i + p.padding).checked_sub(k * p.dilation)?;
    (t % p.stride == 0 && t / p.stride < size).then_some(t / p.stride)
}

/// Splits a row-major index into four coordinates.
fn unravel(mut i: usize, dims: [usize; 4]) -> [usize; 4] {
    let mut out = [0; 4];
    for d in (0..4).rev() {
        out[d] = i % dims[d];
        i /= dims[d];
    }
    out
}

fn at(dims: [usize; 4], c: [usize; 4]) -> usize {
    ((c[0] * dims[1] + c[1]) * dims[2] + c[2]) * dims[3] + c[3]
}

/// Element `index` of the forward output, and Σ|terms| (bias included).
pub fn reference_forward_at(s: &Conv2dShape, x: &[f64], weight: &[f64], bias: Option<&[f64]>, index: usize) -> (f64, f64) {
    let [b, o, oy, ox] = unravel(index, s.y_dims());
    let g = o / s.cout_g();
    let (mut sum, mut mag) = bias.map_or((0.0, 0.0), |bias| (bias[o], bias[o].abs()));
    for ci in 0..s.cin_g() {
        for ky in 0..s.kh {
            let Some(iy) = input_coord(oy, ky, s.h, &s.params) else { continue };
            for kx in 0..s.kw {
                let Some(ix) = input_coord(ox, kx, s.w, &s.params) else { continue };
                let term = weight[at(s.weight_dims(), [o, ci, ky, kx])] * x[at(s.x_dims(), [b, g * s.cin_g() + ci, iy, ix])];
                sum += term;
                mag += term.abs();
            }
        }
    }
    (sum, mag)
}

/// Element `index` of the input gradient, and Σ|terms|.
pub fn reference_grad_input_at(s: &Conv2dShape, dy: &[f64], weight: &[f64], index: usize) -> (f64, f64) {
    let [b, c, iy, ix] = unravel(index, s.x_dims());
    let (g, ci) = (c / s.cin_g(), c % s.cin_g());
    let (mut sum, mut mag) = (0.0, 0.0);
    for o in g * s.cout_g()..(g + 1) * s.cout_g() {
        for ky in 0..s.kh {
            let Some(oy) = output_coord(iy, ky, s.ho, &s.params) else { continue };
            for kx in 0..s.kw {
                let Some(ox) = output_coord(ix, kx, s.wo, &s.params) else { continue };
                let term = weight[at(s.weight_dims(), [o, ci, ky, kx])] * dy[at(s.y_dims(), [b, o, oy, ox])];
                sum += term;
                mag += term.abs();
            }
        }
    }
    (sum, mag)
}

/// Element `index` of the weight gradient, and Σ|terms|.
pub fn reference_grad_weight_at(s: &Conv2dShape, x: &[f64], dy: &[f64], index: usize) -> (f64, f64) {
    let [o, ci, ky, kx] = unravel(index, s.weight_dims());
    let c = o / s.cout_g() * s.cin_g() + ci;
    let (mut sum, mut mag) = (0.0, 0.0);
    for b in 0..s.n {
        for oy in 0..s.ho {
            let Some(iy) = input_coord(oy, ky, s.h, &s.params) else { continue };
            for ox in 0..s.wo {
                let Some(ix) = input_coord(ox, kx, s.w, &s.params) else { continue };
                let term = dy[at(s.y_dims(), [b, o, oy, ox])] * x[at(s.x_dims(), [b, c, iy, ix])];
                sum += term;
                mag += term.abs();
            }
        }
    }
    (sum, mag)
}

/// Element `o` of the bias gradient, and Σ|terms|.
pub fn reference_grad_bias_at(s: &Conv2dShape, dy: &[f64], o: usize) -> (f64, f64) {
    let plane = s.ho * s.wo;
    (0..s.n).flat_map(|b| dy[(b * s.c_out + o) * plane..][..plane].iter()).fold((0.0, 0.0), |(sum, mag), &v| (sum + v, mag + v.abs()))
}

/// The whole forward output.
pub fn reference_forward(s: &Conv2dShape, x: &[f64], weight: &[f64], bias: Option<&[f64]>) -> Vec<f64> {
    (0..s.y_dims().iter().product()).map(|i| reference_forward_at(s, x, weight, bias, i).0).collect()
}

pub fn reference_grad_input(s: &Conv2dShape, dy: &[f64], weight: &[f64]) -> Vec<f64> {
    (0..s.x_dims().iter().product()).map(|i| reference_grad_input_at(s, dy, weight, i).0).collect()
}

pub fn reference_grad_weight(s: &Conv2dShape, x: &[f64], dy: &[f64]) -> Vec<f64> {
    (0..s.weight_dims().iter().product()).map(|i| reference_grad_weight_at(s, x, dy, i).0).collect()
}

pub fn reference_grad_bias(s: &Conv2dShape, dy: &[f64]) -> Vec<f64> {
    (0..s.c_out).map(|o| reference_grad_bias_at(s, dy, o).0).collect()
}
