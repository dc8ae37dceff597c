/*
 * Online mapping through mvrefine's C ABI, the loop a robot runs: walk a trajectory,
 * and at every location (a pose each SPACING metres travelled) render the rig's views
 * of the low-quality mesh map, correct them with the network, and stream them into a
 * map that fuses them (refine's consistency check and TSDF); at the end write the
 * map's mesh.
 *
 *   online_map LQ TRAJECTORY.kitti.txt RIG.toml WEIGHTS OUT.ply
 *              [--spacing 0.65] [--locations N] [--map FILE] [--near R] [--timings] [--stats-at N,...]
 *
 * WEIGHTS: a checkpoint, or init:PRESET (freshly initialised weights, for timing).
 * --locations N: stop once the map holds N locations.
 * --map FILE: load FILE if it exists and go on from the location after the last one it
 *   holds; save the map there before finishing it (a robot that stops and resumes
 *   gets the mesh it would have had without stopping).
 * --near R: the mesh of the blocks within R metres of the last location only (what a
 *   robot asks for around itself), instead of everything.
 * --timings: one line a location (render, correct, fuse in ms); --stats-at: the map's
 *   memory once it holds these many locations. Medians at the end.
 */
#define _POSIX_C_SOURCE 199309L
#include <mvrefine.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define CHECK(call)                                                                  \
    do {                                                                             \
        mvr_status status_ = (call);                                                 \
        if (status_ != MVR_OK) {                                                     \
            fprintf(stderr, "online_map: %s: status %d: %s\n", #call, (int)status_,  \
                    mvr_last_error());                                               \
            return 1;                                                                \
        }                                                                            \
    } while (0)

static double now_ms(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e3 + (double)t.tv_nsec / 1e6;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, size_t n) {
    if (n == 0) return 0.0;
    qsort(v, n, sizeof *v, by_value);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* The next KITTI pose (12 numbers) of f as a row-major 4x4; 0 at the end of the file. */
static int next_pose(FILE *f, double pose[16]) {
    for (int i = 0; i < 12; i++) {
        if (fscanf(f, "%lf", &pose[i]) != 1) return 0;
    }
    pose[12] = 0.0, pose[13] = 0.0, pose[14] = 0.0, pose[15] = 1.0;
    return 1;
}

/* Whether n is one of the comma-separated counts of list. */
static int listed(const char *list, size_t n) {
    for (const char *p = list; p && *p; p = strchr(p, ',') ? strchr(p, ',') + 1 : NULL) {
        if (strtoul(p, NULL, 10) == n) return 1;
    }
    return 0;
}

static void print_stats(const mvr_map_stats *s) {
    printf("map after %zu locations: %zu fused, device %zu blocks %.1f MiB, host %zu blocks %.1f MiB\n",
           s->locations, s->fused, s->device_blocks, (double)s->device_bytes / 1048576.0,
           s->host_blocks, (double)s->host_bytes / 1048576.0);
}

int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: %s LQ TRAJECTORY RIG WEIGHTS OUT.ply [--spacing M] [--locations N] "
                        "[--map FILE] [--near R] [--timings] [--stats-at N,...]\n", argv[0]);
        return 2;
    }
    double spacing = 0.65, near = 0.0;
    size_t max_locations = (size_t)-1;
    const char *map_file = NULL, *stats_at = NULL;
    int timings = 0;
    for (int a = 6; a < argc; a++) {
        int more = a + 1 < argc;
        if (!strcmp(argv[a], "--spacing") && more) spacing = atof(argv[++a]);
        else if (!strcmp(argv[a], "--locations") && more) max_locations = strtoul(argv[++a], NULL, 10);
        else if (!strcmp(argv[a], "--map") && more) map_file = argv[++a];
        else if (!strcmp(argv[a], "--near") && more) near = atof(argv[++a]);
        else if (!strcmp(argv[a], "--stats-at") && more) stats_at = argv[++a];
        else if (!strcmp(argv[a], "--timings")) timings = 1;
        else {
            fprintf(stderr, "online_map: unknown or incomplete option %s\n", argv[a]);
            return 2;
        }
    }
    if (!(spacing > 0.0)) {
        fprintf(stderr, "online_map: --spacing must be > 0 metres\n");
        return 2;
    }
    FILE *trajectory = fopen(argv[2], "r");
    if (!trajectory) {
        fprintf(stderr, "online_map: cannot open %s\n", argv[2]);
        return 1;
    }

    mvr_engine *engine;
    mvr_mesh *lq, *surface;
    mvr_rig *rig;
    mvr_renderer *renderer;
    mvr_refiner *refiner;
    mvr_map *map;
    CHECK(mvr_engine_create(NULL, &engine));
    CHECK(mvr_mesh_load(argv[1], &lq));
    CHECK(mvr_rig_load(argv[3], &rig));
    CHECK(mvr_renderer_create(engine, lq, &renderer));
    CHECK(mvr_mesh_destroy(lq));
    if (!strncmp(argv[4], "init:", 5)) CHECK(mvr_refiner_init(engine, argv[4] + 5, 1, &refiner));
    else CHECK(mvr_refiner_load(engine, argv[4], &refiner));
    /* refine's rule: no depth is fused where the mesh map has no surface. */
    CHECK(mvr_refiner_set_fill_holes(refiner, 0));
    FILE *existing = map_file ? fopen(map_file, "rb") : NULL;
    if (existing) {
        fclose(existing);
        CHECK(mvr_map_load(engine, map_file, &map));
    } else {
        CHECK(mvr_map_create(engine, NULL, &map));
    }
    mvr_map_stats stats;
    CHECK(mvr_map_get_stats(map, &stats));
    size_t skip = stats.locations; /* locations a loaded map holds already */

    size_t count;
    CHECK(mvr_rig_view_count(rig, &count));
    mvr_camera *cameras = calloc(count, sizeof *cameras);
    double pose[16], last[3] = {0.0, 0.0, 0.0};
    CHECK(mvr_rig_cameras(rig, (double[16]){1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}, cameras, count));
    size_t pixels = count * cameras[0].width * cameras[0].height;
    float *features = malloc(pixels * MVR_FEATURES * sizeof(float));
    uint32_t *ids = malloc(pixels * sizeof(uint32_t));
    float *idepth = malloc(pixels * sizeof(float));
    size_t capacity = 1024, timed = 0, seen = 0;
    double *times[4];
    for (int k = 0; k < 4; k++) times[k] = malloc(capacity * sizeof(double));
    if (!cameras || !features || !ids || !idepth || !times[0] || !times[1] || !times[2] || !times[3]) return 1;

    while (stats.locations < max_locations && next_pose(trajectory, pose)) {
        double d2 = 0.0;
        for (int i = 0; i < 3; i++) d2 += (pose[4 * i + 3] - last[i]) * (pose[4 * i + 3] - last[i]);
        if (seen > 0 && d2 < spacing * spacing) continue;
        for (int i = 0; i < 3; i++) last[i] = pose[4 * i + 3];
        if (seen++ < skip) continue;

        double t0 = now_ms();
        CHECK(mvr_rig_cameras(rig, pose, cameras, count));
        CHECK(mvr_renderer_render(renderer, cameras, count, features, pixels * MVR_FEATURES, ids, pixels));
        double t1 = now_ms();
        CHECK(mvr_refiner_correct(refiner, cameras, count, features, pixels * MVR_FEATURES, ids, pixels, idepth, pixels));
        double t2 = now_ms();
        CHECK(mvr_map_add(map, cameras, count, idepth, pixels, features, pixels * MVR_FEATURES));
        double t3 = now_ms();
        CHECK(mvr_map_get_stats(map, &stats));
        if (timed == capacity) {
            capacity *= 2;
            for (int k = 0; k < 4; k++) {
                times[k] = realloc(times[k], capacity * sizeof(double));
                if (!times[k]) return 1;
            }
        }
        times[0][timed] = t1 - t0, times[1][timed] = t2 - t1, times[2][timed] = t3 - t2, times[3][timed] = t3 - t0;
        timed++;
        if (timings) printf("location %zu: render %.1f ms, correct %.1f ms, fuse %.1f ms\n", stats.locations - 1, t1 - t0, t2 - t1, t3 - t2);
        if (listed(stats_at, stats.locations)) print_stats(&stats);
    }
    fclose(trajectory);
    if (timed > 0) {
        printf("median of %zu locations: render %.1f ms, correct %.1f ms, fuse %.1f ms, all %.1f ms\n", timed,
               median(times[0], timed), median(times[1], timed), median(times[2], timed), median(times[3], timed));
    }
    /* Saved before finishing: a resumed run checks these last locations against the next ones. */
    if (map_file) CHECK(mvr_map_save(map, map_file));
    CHECK(mvr_map_finish(map));
    CHECK(mvr_map_get_stats(map, &stats));
    print_stats(&stats);

    size_t vertices, triangles;
    /* The last location's pose: its first camera's. */
    CHECK(mvr_map_mesh(map, near > 0.0 ? cameras[0].world_from_camera : NULL, near, &surface));
    CHECK(mvr_mesh_size(surface, &vertices, &triangles));
    CHECK(mvr_mesh_write_ply(surface, argv[5]));
    printf("mesh: %zu vertices, %zu triangles\n", vertices, triangles);

    CHECK(mvr_mesh_destroy(surface));
    CHECK(mvr_map_destroy(map));
    CHECK(mvr_refiner_destroy(refiner));
    CHECK(mvr_renderer_destroy(renderer));
    CHECK(mvr_rig_destroy(rig));
    CHECK(mvr_engine_destroy(engine));
    for (int k = 0; k < 4; k++) free(times[k]);
    free(cameras), free(features), free(ids), free(idepth);
    return 0;
}
