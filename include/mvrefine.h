/*
 * mvrefine: corrects the inverse depth of views rendered from a low-quality mesh with
 * a CNN that looks at several views at once. The C ABI of the Rust library
 * (src/api/ffi.rs; docs/embedding.md). C99.
 *
 * Conventions: OpenCV camera axes (x right, y down, z forward); pixel (row i, column j)
 * centred at (u, v) = (j, i); poses world_from_camera, row-major 4x4, metres; inverse
 * depth 1/z in 1/m, 0 where there is no surface. Images are row-major float planes,
 * row 0 first: a sensor_msgs/Image of encoding 32FC1 (step = 4 * width).
 *
 * Every function but mvr_version and mvr_last_error returns an mvr_status; on failure
 * mvr_last_error() gives the message (per thread). Handles are opaque; a destroyed or
 * foreign handle is refused with MVR_ERROR_INVALID_HANDLE. Buffers belong to the
 * caller and come with their lengths in elements, which are checked.
 *
 * Threads: every function may be called from any thread. The work of handles made
 * from one engine runs one call at a time (the engine's Vulkan context records one
 * submission at a time); engines of their own run in parallel.
 */
#ifndef MVREFINE_H
#define MVREFINE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Feature channels of a rendered view: d_lq, r, g, b, nx, ny, nz, area. */
#define MVR_FEATURES 8

typedef enum mvr_status {
    MVR_OK = 0,
    MVR_ERROR_NULL_POINTER = 1,     /* a required pointer argument is null */
    MVR_ERROR_INVALID_HANDLE = 2,   /* destroyed, of another kind, or never made */
    MVR_ERROR_BUFFER_SIZE = 3,      /* a buffer's length is not what the call needs */
    MVR_ERROR_INVALID_ARGUMENT = 4, /* out of range or malformed (camera, preset, mesh) */
    MVR_ERROR_FILE = 5,             /* a file cannot be read or is not what was expected */
    MVR_ERROR_MISMATCH = 6,         /* inputs that do not fit, e.g. views of another size than the checkpoint's */
    MVR_ERROR_DEVICE = 7,           /* no Vulkan loader, driver or matching device */
    MVR_ERROR_INTERNAL = 8,         /* a bug inside mvrefine: a fault no input should cause, or a panic caught at the boundary */
    MVR_ERROR_OUT_OF_MEMORY = 9     /* what the call needs does not fit the device's memory */
} mvr_status;

typedef struct mvr_engine mvr_engine;
typedef struct mvr_mesh mvr_mesh;
typedef struct mvr_rig mvr_rig;
typedef struct mvr_renderer mvr_renderer;
typedef struct mvr_refiner mvr_refiner;
typedef struct mvr_map mvr_map;

/* One view: its size, intrinsics (pixels) and pose. */
typedef struct mvr_camera {
    uint32_t width;
    uint32_t height;
    double fx;
    double fy;
    double cx;
    double cy;
    double world_from_camera[16]; /* row-major 4x4, rigid, metres */
} mvr_camera;

/* "MAJOR.MINOR.PATCH", static storage. */
const char *mvr_version(void);
/* The message of this thread's last failed call ("" after a success); valid until the
   thread's next call. */
const char *mvr_last_error(void);

/* device: NULL chooses as the mvrefine command line does (MVREFINE_DEVICE, else a
   discrete GPU over an integrated one, over a virtual one, over the CPU); else an index
   of `mvrefine info` or a case-insensitive name substring. */
mvr_status mvr_engine_create(const char *device, mvr_engine **out);
mvr_status mvr_engine_destroy(mvr_engine *engine);

/* An OBJ or PLY file. */
mvr_status mvr_mesh_load(const char *path, mvr_mesh **out);
/* positions: 3 floats a vertex; colors: NULL (grey) or 3 floats in [0, 1] a vertex;
   triangles: 3 vertex indices each. */
mvr_status mvr_mesh_create(const float *positions, size_t vertex_count, const float *colors,
                           const uint32_t *triangles, size_t triangle_count, mvr_mesh **out);
mvr_status mvr_mesh_destroy(mvr_mesh *mesh);

/* A rig file (TOML, docs/rig.md): the cameras rendered at each trajectory pose. */
mvr_status mvr_rig_load(const char *path, mvr_rig **out);
mvr_status mvr_rig_view_count(const mvr_rig *rig, size_t *count);
/* The rig's cameras at world_from_pose (16 doubles, row-major, in the rig's pose frame:
   a KITTI or TUM trajectory line); count must be mvr_rig_view_count's. */
mvr_status mvr_rig_cameras(const mvr_rig *rig, const double *world_from_pose,
                           mvr_camera *cameras, size_t count);
mvr_status mvr_rig_destroy(mvr_rig *rig);

/* The mesh uploaded to the engine's device (the mesh handle may be destroyed after). */
mvr_status mvr_renderer_create(mvr_engine *engine, const mvr_mesh *mesh, mvr_renderer **out);
/* Renders count cameras of one size h x w: features gets count * MVR_FEATURES * h * w
   floats (view-major, each channel a row-major plane; channel 0 is the inverse depth),
   ids count * h * w triangle ids (0: background). */
mvr_status mvr_renderer_render(mvr_renderer *renderer, const mvr_camera *cameras, size_t count,
                               float *features, size_t features_len, uint32_t *ids, size_t ids_len);
mvr_status mvr_renderer_destroy(mvr_renderer *renderer);

/* A checkpoint (safetensors of mvrefine train or export). */
mvr_status mvr_refiner_load(mvr_engine *engine, const char *checkpoint, mvr_refiner **out);
/* Freshly initialised weights of a preset ("paper", "small", "tiny"; attention, fused
   transform), seeded as `mvrefine init`: for timing, not for correcting. */
mvr_status mvr_refiner_init(mvr_engine *engine, const char *preset, uint64_t seed, mvr_refiner **out);
/* The view size the network takes. */
mvr_status mvr_refiner_image_size(const mvr_refiner *refiner, uint32_t *width, uint32_t *height);
/* Where the mesh has no surface (d_lq = 0): fill != 0 (the default) keeps the network's
   d* there, as `mvrefine eval` measures it; fill == 0 keeps 0 there, as `mvrefine
   refine` does before fusing. */
mvr_status mvr_refiner_set_fill_holes(mvr_refiner *refiner, int fill);
/* Corrects one location's views (as mvr_renderer_render gives them) in one forward:
   idepth gets count * h * w floats, each view's corrected inverse depth d* =
   max(d_lq + delta, 0). */
mvr_status mvr_refiner_correct(mvr_refiner *refiner, const mvr_camera *cameras, size_t count,
                               const float *features, size_t features_len,
                               const uint32_t *ids, size_t ids_len,
                               float *idepth, size_t idepth_len);
mvr_status mvr_refiner_destroy(mvr_refiner *refiner);

/* A map: locations streamed in, fused with `mvrefine refine`'s consistency rule into
   its device TSDF (blocks far from the recent views move to the host and come back when
   a view nears them again); the mesh near a pose or of everything on request. The
   fields are refine's options of the same names; mvr_map_options_default gives refine's
   defaults (voxel 0.02, truncation 0 = four voxels, max_depth 6, consistent_views 2,
   consistency_tolerance 0.02, consistency_window 4, free_space_views 1, fallback true). */
typedef struct mvr_map_options {
    double voxel;                  /* metres */
    double truncation;             /* metres; 0: four voxels */
    double max_depth;              /* depths further are not fused, metres */
    uint32_t consistent_views;     /* views of other locations that must agree (0: no check) */
    double consistency_tolerance;  /* a fraction of the depth */
    uint32_t consistency_window;   /* locations on each side a location is checked against */
    uint32_t free_space_views;     /* views that may see through a pixel's point */
    bool fallback;                 /* where the check drops a pixel, fuse the features' d_lq */
} mvr_map_options;

/* What a map holds: locations added and fused (a location is fused once
   consistency_window more came, or at mvr_map_finish), blocks of 8^3 voxels on the
   device and on the host, their memory in bytes (host: evicted blocks and the views
   the window keeps), pixels with a surface checked and those fused as proposed. */
typedef struct mvr_map_stats {
    size_t locations;
    size_t fused;
    size_t device_blocks;
    size_t host_blocks;
    uint64_t device_bytes;
    uint64_t host_bytes;
    size_t surface_pixels;
    size_t kept_pixels;
} mvr_map_stats;

mvr_status mvr_map_options_default(mvr_map_options *out);
/* options: NULL for the defaults. */
mvr_status mvr_map_create(mvr_engine *engine, const mvr_map_options *options, mvr_map **out);
/* A file mvr_map_save wrote; adding locations to it continues as if it had never stopped. */
mvr_status mvr_map_load(mvr_engine *engine, const char *path, mvr_map **out);
/* One location: count cameras of one size h x w, idepth count * h * w inverse depths
   (finite, >= 0; 0: no surface), e.g. mvr_refiner_correct's, or raw depth; features NULL
   or the views' count * MVR_FEATURES * h * w rendered features (colour, and d_lq as the
   fallback). A failed call leaves the map as it was. */
mvr_status mvr_map_add(mvr_map *map, const mvr_camera *cameras, size_t count,
                       const float *idepth, size_t idepth_len,
                       const float *features, size_t features_len);
/* Fuses the locations still waiting for later neighbours (the end of a trajectory). */
mvr_status mvr_map_finish(mvr_map *map);
/* The surface (a new mesh handle) of the blocks within radius metres of the camera
   centre of world_from_camera (16 doubles, row-major, rigid), or of everything where
   world_from_camera is NULL (radius unused). Read it with mvr_mesh_size and
   mvr_mesh_copy, write it with mvr_mesh_write_ply, render it with a renderer. */
mvr_status mvr_map_mesh(const mvr_map *map, const double *world_from_camera, double radius, mvr_mesh **out);
/* Written atomically: a process killed meanwhile leaves the previous file intact. */
mvr_status mvr_map_save(const mvr_map *map, const char *path);
mvr_status mvr_map_get_stats(const mvr_map *map, mvr_map_stats *out);
mvr_status mvr_map_destroy(mvr_map *map);

/* A mesh's size, then its arrays into the caller's buffers: positions 3 * vertex_count
   floats, colors NULL or 3 * vertex_count floats in [0, 1], triangles 3 * triangle_count
   vertex indices. */
mvr_status mvr_mesh_size(const mvr_mesh *mesh, size_t *vertex_count, size_t *triangle_count);
mvr_status mvr_mesh_copy(const mvr_mesh *mesh, float *positions, size_t positions_len,
                         float *colors, size_t colors_len, uint32_t *triangles, size_t triangles_len);
/* Binary PLY with vertex colours, written atomically. */
mvr_status mvr_mesh_write_ply(const mvr_mesh *mesh, const char *path);

#ifdef __cplusplus
}
#endif

#endif /* MVREFINE_H */
