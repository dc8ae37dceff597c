#version 450
// From the squared global gradient norm, writes out[0] = norm and
// out[1] = min(1, max_norm / (norm + 1e-6)): the factor that clips the gradients,
// applied on the device by adam.comp and scale_by_factor.comp.
layout(local_size_x = 1) in;

layout(set = 0, binding = 0) readonly buffer SumSquares { float sum_squares[]; };
layout(set = 0, binding = 1) writeonly buffer Out { float out_[]; };
layout(push_constant) uniform Push { float max_norm; } p;

void main() {
    float norm = sqrt(sum_squares[0]);
    out_[0] = norm;
    out_[1] = min(1.0, p.max_norm / (norm + 1e-6));
}
