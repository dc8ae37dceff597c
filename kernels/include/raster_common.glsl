// Shared by the rasterisation kernels: the camera (push constants) and the triangle
// geometry in the camera frame. Triangles are stored expanded, 9 floats each (three
// world-space vertices), in chunks that respect the storage-buffer range.

layout(push_constant) uniform Push {
    vec4 camera_from_world_row0;  // rows of the 3x4 rigid transform
    vec4 camera_from_world_row1;
    vec4 camera_from_world_row2;
    float fx, fy, cx, cy;
    uint width, height;
    float near_z, far_z;
    uint count;   // triangles in this chunk
    uint base;    // global index of the chunk's first triangle
    uint view;    // output view (resolve only)
    // Visibility only: a triangle's bounding box is rasterised in blocks of
    // block_rows x block_cols pixels, block block_base + gl_WorkGroupID.z here.
    uint block_rows, block_cols, block_base;
} p;

vec3 to_camera(vec3 w) {
    vec4 h = vec4(w, 1.0);
    return vec3(dot(p.camera_from_world_row0, h), dot(p.camera_from_world_row1, h), dot(p.camera_from_world_row2, h));
}

// The ray through the centre of pixel (row i, column j), with z = 1.
vec3 pixel_ray(uint i, uint j) {
    return vec3((float(j) - p.cx) / p.fx, (float(i) - p.cy) / p.fy, 1.0);
}
