//! The f64 CPU references of the warp and its backward, which the checks compare with.

use super::*;

/// Bilinear taps of position p: (x, y, weight) for the four neighbours.
fn taps(p: [f64; 2]) -> [(i64, i64, f64); 4] {
    let (x0, y0) = (p[0].floor(), p[1].floor());
    let (fx, fy) = (p[0] - x0, p[1] - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    [(x0, y0, (1.0 - fx) * (1.0 - fy)), (x0 + 1, y0, fx * (1.0 - fy)), (x0, y0 + 1, (1.0 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)]
}

/// Host data of a batch for the references: src [N, C, H, W], idepth [N, H, W].
pub struct Batch<'a> {
    pub src: &'a [f64],
    pub idepth: &'a [f64],
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

/// One pair and target pixel, with its projection, as [`Batch::each_projection`] visits them.
pub struct Visit<'g> {
    pub q: usize,
    pub t: usize,
    pub n: usize,
    pub geometry: &'g PairGeometry,
    pub px: usize,
    pub d: f64,
    pub xn: [f64; 4],
    pub p: [f64; 2],
    pub front: bool,
}

impl Batch<'_> {
    /// Calls `visit` for every pair of `table` and every target pixel.
    pub fn each_projection<'g>(&self, table: &[(usize, usize)], geometry: &'g [PairGeometry], scale: f64, mut visit: impl FnMut(Visit<'g>)) {
        let hw = self.h * self.w;
        for (q, (&(t, n), g)) in table.iter().zip(geometry).enumerate() {
            for px in 0..hw {
                let d = self.idepth[t * hw + px];
                let (xn, p, front) = g.project(px / self.w, px % self.w, d, scale);
                visit(Visit { q, t, n, geometry: g, px, d, xn, p, front });
            }
        }
    }

    fn sample(&self, n: usize, c: usize, p: [f64; 2]) -> f64 {
        taps(p)
            .iter()
            .filter(|&&(x, y, _)| x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h)
            .map(|&(x, y, wt)| wt * self.src[((n * self.c + c) * self.h + y as usize) * self.w + x as usize])
            .sum()
    }

    /// One pair's outputs at target pixel (i, j) with inverse depth d:
    /// (warped channels, reprojected inverse depth, x_n, valid).
    pub fn pixel(&self, g: &PairGeometry, n: usize, i: usize, j: usize, d: f64, scale: f64) -> (Vec<f64>, f64, [f64; 4], bool) {
        let (xn, p, front) = g.project(i, j, d, scale);
        let warped = (0..self.c).map(|c| if front { self.sample(n, c, p) } else { 0.0 }).collect();
        let inside = p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (self.w - 1) as f64 && p[1] <= (self.h - 1) as f64;
        (warped, if front { xn[3] / xn[2] } else { 0.0 }, xn, front && inside)
    }
}

/// How much each warped value depends on where it is sampled: |∂warped/∂p| times the
/// reach of p_n's rounding ([`PairGeometry::position_reach`]). The warp's tolerance is
/// relative to |warped| plus this.
pub fn sampling_sensitivity(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], scale: f64) -> Vec<f64> {
    let (c, h, w) = (batch.c, batch.h, batch.w);
    let hw = h * w;
    let mut out = vec![0.0; table.len() * c * hw];
    batch.each_projection(table, geometry, scale, |v| {
        if !v.front {
            return;
        }
        let [reach_x, reach_y] = v.geometry.position_reach(v.px / w, v.px % w, v.d, scale);
        let (x0, y0) = (v.p[0].floor() as i64, v.p[1].floor() as i64);
        for ch in 0..c {
            let tap = |x: i64, y: i64| if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h { batch.src[((v.n * c + ch) * h + y as usize) * w + x as usize] } else { 0.0 };
            let slope_x = (tap(x0 + 1, y0) - tap(x0, y0)).abs().max((tap(x0 + 1, y0 + 1) - tap(x0, y0 + 1)).abs());
            let slope_y = (tap(x0, y0 + 1) - tap(x0, y0)).abs().max((tap(x0 + 1, y0 + 1) - tap(x0 + 1, y0)).abs());
            out[(v.q * c + ch) * hw + v.px] = slope_x * reach_x + slope_y * reach_y;
        }
    });
    out
}

/// The f64 reference of [`warp`]: (warped, reproj, xn, valid), laid out as the device's.
pub fn reference(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], scale: f64) -> [Vec<f64>; 4] {
    let (c, hw) = (batch.c, batch.h * batch.w);
    let p = table.len();
    let mut out = [vec![0.0; p * c * hw], vec![0.0; p * hw], vec![0.0; p * 4 * hw], vec![0.0; p * hw]];
    batch.each_projection(table, geometry, scale, |v| {
        let (q, px) = (v.q, v.px);
        let inside = v.p[0] >= 0.0 && v.p[1] >= 0.0 && v.p[0] <= (batch.w - 1) as f64 && v.p[1] <= (batch.h - 1) as f64;
        for ch in 0..c {
            out[0][(q * c + ch) * hw + px] = if v.front { batch.sample(v.n, ch, v.p) } else { 0.0 };
        }
        out[1][q * hw + px] = if v.front { v.xn[3] / v.xn[2] } else { 0.0 };
        for k in 0..4 {
            out[2][(q * 4 + k) * hw + px] = v.xn[k];
        }
        out[3][q * hw + px] = f64::from(u8::from(v.front && inside));
    });
    out
}

/// The f64 reference of [`backward_src`], and each element's magnitude: the sum over
/// its terms of |dwarped| · (weight + the weight's sensitivity to p_n).
pub fn reference_backward_src(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], dwarped: &[f64], scale: f64, views: usize) -> (Vec<f64>, Vec<f64>) {
    let (c, h, w) = (batch.c, batch.h, batch.w);
    let hw = h * w;
    let (mut dsrc, mut magnitude) = (vec![0.0; views * c * hw], vec![0.0; views * c * hw]);
    batch.each_projection(table, geometry, scale, |v| {
        if !v.front {
            return;
        }
        // A weight moves by at most |δp|₁ when p does.
        let [reach_x, reach_y] = v.geometry.position_reach(v.px / w, v.px % w, v.d, scale);
        for (x, y, wt) in taps(v.p) {
            if x < 0 || y < 0 || x as usize >= w || y as usize >= h {
                continue;
            }
            for ch in 0..c {
                let g = dwarped[(v.q * c + ch) * hw + v.px];
                let at = ((v.n * c + ch) * h + y as usize) * w + x as usize;
                dsrc[at] += wt * g;
                magnitude[at] += g.abs() * (wt + reach_x + reach_y);
            }
        }
    });
    (dsrc, magnitude)
}


/// The f64 reference of [`backward_depth`] with both paths, from the analytic
/// derivatives, with the sum of |terms| of each element; `kinks[i]` marks pixels whose sampling position is within `margin`
/// of an integer (where the bilinear sample is not differentiable).
pub fn reference_backward_depth(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], dwarped: &[f64], dreproj: &[f64], scale: f64, views: usize, margin: f64) -> (Vec<f64>, Vec<f64>, Vec<bool>) {
    let (c, h, w) = (batch.c, batch.h, batch.w);
    let hw = h * w;
    let (mut grad, mut magnitude, mut kinks) = (vec![0.0; views * hw], vec![0.0; views * hw], vec![false; views * hw]);
    batch.each_projection(table, geometry, scale, |v| {
        if !v.front {
            return;
        }
        let (q, px, xn, p, g) = (v.q, v.px, v.xn, v.p, v.geometry);
        let frac = |x: f64| (x - x.round()).abs();
        kinks[v.t * hw + px] |= frac(p[0]) < margin || frac(p[1]) < margin || xn[2] < margin;
        let slope = [g.t_nt[0][3], g.t_nt[1][3], g.t_nt[2][3], g.t_nt[3][3]];
        let z = xn[2];
        let mut total = dreproj[q * hw + px] * (slope[3] * z - xn[3] * slope[2]) / (z * z);
        let mut size = total.abs();
        let dp = [g.source[0] * scale * (slope[0] * z - xn[0] * slope[2]) / (z * z), g.source[1] * scale * (slope[1] * z - xn[1] * slope[2]) / (z * z)];
        let (fx, fy) = (p[0] - p[0].floor(), p[1] - p[1].floor());
        let dwx = [-(1.0 - fy), 1.0 - fy, -fy, fy];
        let dwy = [-(1.0 - fx), -fx, 1.0 - fx, fx];
        for (k, (x, y, _)) in taps(p).into_iter().enumerate() {
            if x < 0 || y < 0 || x as usize >= w || y as usize >= h {
                continue;
            }
            let products = (0..c).map(|ch| dwarped[(q * c + ch) * hw + px] * batch.src[((v.n * c + ch) * h + y as usize) * w + x as usize]);
            let (dot, abs_dot) = products.fold((0.0, 0.0), |(s, a), t| (s + t, a + t.abs()));
            total += dot * (dwx[k] * dp[0] + dwy[k] * dp[1]);
            size += abs_dot * (dwx[k].abs() * dp[0].abs() + dwy[k].abs() * dp[1].abs());
        }
        grad[v.t * hw + px] += total;
        magnitude[v.t * hw + px] += size;
    });
    (grad, magnitude, kinks)
}

/// T_{n,t} = P_n⁻¹ · P_t for rigid poses.
pub fn relative(pn: &[[f64; 4]; 4], pt: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut inv = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = pn[j][i];
        }
        inv[i][3] = -(0..3).map(|k| pn[k][i] * pn[k][3]).sum::<f64>();
    }
    inv[3][3] = 1.0;
    std::array::from_fn(|i| std::array::from_fn(|j| (0..4).map(|k| inv[i][k] * pt[k][j]).sum()))
}

