/*
 * One location of a trajectory through mvrefine's C ABI: loads a low-quality and a
 * high-quality mesh, renders the rig's views of the low-quality one at the location,
 * corrects them with a checkpoint, and prints the iMAE (mean |d - d_hq| over the
 * pixels where the high-quality mesh has a surface) before and after.
 *
 *   correct_views LQ HQ TRAJECTORY.kitti.txt RIG.toml WEIGHTS.safetensors [OUT.f32 [LINE]]
 *
 * TRAJECTORY: KITTI poses (12 numbers a line); LINE (default 0) picks the location.
 * OUT: the corrected inverse depth, count * h * w raw floats (native byte order).
 */
#include <mvrefine.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#define CHECK(call)                                                               \
    do {                                                                          \
        mvr_status status_ = (call);                                              \
        if (status_ != MVR_OK) {                                                  \
            fprintf(stderr, "correct_views: %s: status %d: %s\n", #call, (int)status_, \
                    mvr_last_error());                                            \
            return 1;                                                             \
        }                                                                         \
    } while (0)

/* Reads line `line` of a KITTI pose file into a row-major 4x4. */
static int read_kitti_pose(const char *path, int line, double pose[16]) {
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "correct_views: cannot open %s\n", path);
        return 1;
    }
    for (int l = 0; l <= line; l++) {
        for (int i = 0; i < 12; i++) {
            if (fscanf(f, "%lf", &pose[i]) != 1) {
                fprintf(stderr, "correct_views: %s: line %d is not 12 numbers\n", path, l + 1);
                fclose(f);
                return 1;
            }
        }
    }
    fclose(f);
    pose[12] = 0.0, pose[13] = 0.0, pose[14] = 0.0, pose[15] = 1.0;
    return 0;
}

/* Mean |d - d_hq| over the pixels with d_hq > 0 (the paper's iMAE). */
static double imae(const float *d, const float *hq, size_t n) {
    double sum = 0.0;
    size_t count = 0;
    for (size_t i = 0; i < n; i++) {
        if (hq[i] > 0.0f) {
            sum += fabs((double)d[i] - (double)hq[i]);
            count++;
        }
    }
    return count ? sum / (double)count : NAN;
}

int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: %s LQ HQ TRAJECTORY RIG WEIGHTS [OUT.f32 [LINE]]\n", argv[0]);
        return 2;
    }
    double pose[16];
    if (read_kitti_pose(argv[3], argc > 7 ? atoi(argv[7]) : 0, pose)) return 1;
    printf("mvrefine %s\n", mvr_version());

    mvr_engine *engine;
    mvr_mesh *lq, *hq;
    mvr_rig *rig;
    mvr_renderer *render_lq, *render_hq;
    mvr_refiner *refiner;
    CHECK(mvr_engine_create(NULL, &engine));
    CHECK(mvr_mesh_load(argv[1], &lq));
    CHECK(mvr_mesh_load(argv[2], &hq));
    CHECK(mvr_rig_load(argv[4], &rig));
    CHECK(mvr_renderer_create(engine, lq, &render_lq));
    CHECK(mvr_renderer_create(engine, hq, &render_hq));
    CHECK(mvr_refiner_load(engine, argv[5], &refiner));

    size_t count;
    CHECK(mvr_rig_view_count(rig, &count));
    mvr_camera *cameras = calloc(count, sizeof *cameras);
    CHECK(mvr_rig_cameras(rig, pose, cameras, count));
    size_t pixels = count * cameras[0].width * cameras[0].height, plane = pixels / count;
    float *features = malloc(pixels * MVR_FEATURES * sizeof(float));
    float *hq_features = malloc(pixels * MVR_FEATURES * sizeof(float));
    uint32_t *ids = malloc(pixels * sizeof(uint32_t)), *hq_ids = malloc(pixels * sizeof(uint32_t));
    float *corrected = malloc(pixels * sizeof(float));
    float *lq_idepth = malloc(pixels * sizeof(float));
    float *hq_idepth = malloc(pixels * sizeof(float));
    if (!features || !hq_features || !ids || !hq_ids || !corrected || !lq_idepth || !hq_idepth) return 1;

    CHECK(mvr_renderer_render(render_lq, cameras, count, features, pixels * MVR_FEATURES, ids, pixels));
    CHECK(mvr_renderer_render(render_hq, cameras, count, hq_features, pixels * MVR_FEATURES, hq_ids, pixels));
    CHECK(mvr_refiner_correct(refiner, cameras, count, features, pixels * MVR_FEATURES, ids, pixels, corrected, pixels));

    /* Channel 0 of each view's features is its inverse depth. */
    for (size_t v = 0; v < count; v++) {
        for (size_t i = 0; i < plane; i++) {
            lq_idepth[v * plane + i] = features[v * MVR_FEATURES * plane + i];
            hq_idepth[v * plane + i] = hq_features[v * MVR_FEATURES * plane + i];
        }
    }
    printf("%zu views of %ux%u\n", count, cameras[0].width, cameras[0].height);
    printf("iMAE before: %.6f\n", imae(lq_idepth, hq_idepth, pixels));
    printf("iMAE after:  %.6f\n", imae(corrected, hq_idepth, pixels));

    if (argc > 6) {
        FILE *out = fopen(argv[6], "wb");
        if (!out || fwrite(corrected, sizeof(float), pixels, out) != pixels || fclose(out) != 0) {
            fprintf(stderr, "correct_views: cannot write %s\n", argv[6]);
            return 1;
        }
    }
    CHECK(mvr_refiner_destroy(refiner));
    CHECK(mvr_renderer_destroy(render_hq));
    CHECK(mvr_renderer_destroy(render_lq));
    CHECK(mvr_rig_destroy(rig));
    CHECK(mvr_mesh_destroy(hq));
    CHECK(mvr_mesh_destroy(lq));
    CHECK(mvr_engine_destroy(engine));
    free(cameras), free(features), free(hq_features), free(ids), free(hq_ids), free(corrected), free(lq_idepth), free(hq_idepth);
    return 0;
}
