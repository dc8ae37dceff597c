// The Sobel differences of the gradient loss at element i of a stack of h x w planes:
// sx, sy = Sx(e), Sy(e) of e = pred - target (un-normalised 3x3 Sobel, correlation:
// Sx = [[-1,0,1],[-2,0,2],[-1,0,1]], Sy its transpose). Returns false where the pixel's
// 3x3 neighbourhood leaves the image or holds a pixel outside the mask (the eroded
// mask). Expects the buffers pred, target, mask and push constants p.h, p.w.
float sobel_e(uint i) { return pred[i] - target[i]; }

bool sobel_at(uint i, out float sx, out float sy) {
    sx = 0.0;
    sy = 0.0;
    uint r = (i / p.w) % p.h;
    uint c = i % p.w;
    if (r == 0u || c == 0u || r + 1u >= p.h || c + 1u >= p.w) return false;
    uint up = i - p.w;
    uint down = i + p.w;
    for (int dc = -1; dc <= 1; ++dc) {
        if (mask[uint(int(up) + dc)] == 0u || mask[uint(int(i) + dc)] == 0u || mask[uint(int(down) + dc)] == 0u) return false;
    }
    sx = (sobel_e(up + 1u) - sobel_e(up - 1u)) + 2.0 * (sobel_e(i + 1u) - sobel_e(i - 1u)) + (sobel_e(down + 1u) - sobel_e(down - 1u));
    sy = (sobel_e(down - 1u) - sobel_e(up - 1u)) + 2.0 * (sobel_e(down) - sobel_e(up)) + (sobel_e(down + 1u) - sobel_e(up + 1u));
    return true;
}
