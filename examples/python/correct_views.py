#!/usr/bin/env python3
"""One location through mvrefine's C ABI from Python (ctypes, the standard library
only): the same steps as examples/c/correct_views.c, with the same output.

    correct_views.py --lib libmvrefine.so LQ HQ TRAJECTORY RIG WEIGHTS [--out OUT.f32] [--line N]
"""
import argparse
import ctypes as C
import math
import sys

FEATURES = 8


class Camera(C.Structure):
    _fields_ = [("width", C.c_uint32), ("height", C.c_uint32), ("fx", C.c_double), ("fy", C.c_double),
                ("cx", C.c_double), ("cy", C.c_double), ("world_from_camera", C.c_double * 16)]


def load(path):
    lib = C.CDLL(path)
    handle = C.c_void_p
    out = C.POINTER(C.c_void_p)
    signatures = {
        "mvr_engine_create": [C.c_char_p, out],
        "mvr_engine_destroy": [handle],
        "mvr_mesh_load": [C.c_char_p, out],
        "mvr_mesh_destroy": [handle],
        "mvr_rig_load": [C.c_char_p, out],
        "mvr_rig_view_count": [handle, C.POINTER(C.c_size_t)],
        "mvr_rig_cameras": [handle, C.POINTER(C.c_double), C.POINTER(Camera), C.c_size_t],
        "mvr_rig_destroy": [handle],
        "mvr_renderer_create": [handle, handle, out],
        "mvr_renderer_render": [handle, C.POINTER(Camera), C.c_size_t, C.POINTER(C.c_float), C.c_size_t, C.POINTER(C.c_uint32), C.c_size_t],
        "mvr_renderer_destroy": [handle],
        "mvr_refiner_load": [handle, C.c_char_p, out],
        "mvr_refiner_correct": [handle, C.POINTER(Camera), C.c_size_t, C.POINTER(C.c_float), C.c_size_t, C.POINTER(C.c_uint32), C.c_size_t, C.POINTER(C.c_float), C.c_size_t],
        "mvr_refiner_destroy": [handle],
    }
    for name, args in signatures.items():
        f = getattr(lib, name)
        f.argtypes, f.restype = args, C.c_int
    lib.mvr_version.restype = lib.mvr_last_error.restype = C.c_char_p
    return lib


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lib", required=True, help="path of libmvrefine.so")
    for name in ["lq", "hq", "trajectory", "rig", "weights"]:
        p.add_argument(name)
    p.add_argument("--out", help="write the corrected inverse depth here (raw f32)")
    p.add_argument("--line", type=int, default=0, help="the trajectory line of the location")
    a = p.parse_args()
    lib = load(a.lib)

    def check(name, *args):
        status = getattr(lib, name)(*args)
        if status != 0:
            sys.exit(f"correct_views.py: {name}: status {status}: {lib.mvr_last_error().decode()}")

    def make(name, *args):
        h = C.c_void_p()
        check(name, *args, C.byref(h))
        return h

    with open(a.trajectory) as f:
        line = [l for l in f if l.strip()][a.line]
    pose = (C.c_double * 16)(*[float(x) for x in line.split()[:12]], 0.0, 0.0, 0.0, 1.0)
    print(f"mvrefine {lib.mvr_version().decode()}")
    engine = make("mvr_engine_create", None)
    lq, hq = make("mvr_mesh_load", a.lq.encode()), make("mvr_mesh_load", a.hq.encode())
    rig = make("mvr_rig_load", a.rig.encode())
    render_lq, render_hq = make("mvr_renderer_create", engine, lq), make("mvr_renderer_create", engine, hq)
    refiner = make("mvr_refiner_load", engine, a.weights.encode())

    count = C.c_size_t()
    check("mvr_rig_view_count", rig, C.byref(count))
    n = count.value
    cameras = (Camera * n)()
    check("mvr_rig_cameras", rig, pose, cameras, n)
    pixels = n * cameras[0].width * cameras[0].height
    plane = pixels // n
    features, hq_features = (C.c_float * (pixels * FEATURES))(), (C.c_float * (pixels * FEATURES))()
    ids, hq_ids = (C.c_uint32 * pixels)(), (C.c_uint32 * pixels)()
    corrected = (C.c_float * pixels)()
    check("mvr_renderer_render", render_lq, cameras, n, features, pixels * FEATURES, ids, pixels)
    check("mvr_renderer_render", render_hq, cameras, n, hq_features, pixels * FEATURES, hq_ids, pixels)
    check("mvr_refiner_correct", refiner, cameras, n, features, pixels * FEATURES, ids, pixels, corrected, pixels)

    def idepth(buffer):
        return [buffer[v * FEATURES * plane + i] for v in range(n) for i in range(plane)]

    def imae(d, ref):
        errors = [abs(x - r) for x, r in zip(d, ref) if r > 0.0]
        return sum(errors) / len(errors) if errors else math.nan

    hq_depth = idepth(hq_features)
    print(f"{n} views of {cameras[0].width}x{cameras[0].height}")
    print(f"iMAE before: {imae(idepth(features), hq_depth):.6f}")
    print(f"iMAE after:  {imae(list(corrected), hq_depth):.6f}")
    if a.out:
        with open(a.out, "wb") as f:
            f.write(bytes(corrected))
    for name, h in [("mvr_refiner_destroy", refiner), ("mvr_renderer_destroy", render_hq), ("mvr_renderer_destroy", render_lq),
                    ("mvr_rig_destroy", rig), ("mvr_mesh_destroy", hq), ("mvr_mesh_destroy", lq), ("mvr_engine_destroy", engine)]:
        check(name, h)


if __name__ == "__main__":
    main()
