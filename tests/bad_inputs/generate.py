#!/usr/bin/env python3
"""Writes the bad-input corpus (tests/bad_inputs/) and its manifest, cases.toml.

Every case is a damaged or hostile input, the mvrefine command that reads it, and a
fragment of the error it must give; tests/bad_inputs.rs runs them all (docs in
README.md here). Standard library only, except the EXR cases, which need numpy and
OpenEXR (`pip install numpy OpenEXR`); without them those files are left as they are.

    python3 tests/bad_inputs/generate.py
"""
import json
import os
import struct
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = []

# Commands a case's file goes into. {file}: the case's file; {good}: valid inputs
# (good/); {out}: an empty scratch folder holding `existing.exr`, which must survive;
# {weights}: the shipped weights; {data}: a valid rendered dataset copied into {out}.
RENDER_VIEW = ["mvrefine", "render-view", "--mesh", "{file}", "--intrinsics", "40,40,16,12", "--size", "32x24", "--pose", "{good}/pose.txt", "--out", "{out}/existing.exr"]
RENDER = ["mvrefine", "render", "--lq", "{good}/box.obj", "--hq", "{good}/box.obj", "--trajectory", "{good}/trajectory.kitti.txt", "--perturbations", "0", "--out", "{out}/data"]
EVAL = ["mvrefine", "eval", "--data", "{out}/data", "--split", "all", "--weights", "{weights}"]


def case(name, content, command, error, setup=None, note="", names="", warnings=()):
    """`content`: bytes or str, or None for a command-line case with no file.
    `warnings`: with error "OK", fragments of the warnings the command must print."""
    assert not warnings or error == "OK", name
    path = None
    if content is not None:
        path = os.path.join(HERE, name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "wb") as f:
            f.write(content.encode() if isinstance(content, str) else content)
    CASES.append({"name": name, "file": name if content is not None else "", "command": command, "error": error, "setup": setup or "", "note": note, "names": names,
                  "warnings": list(warnings)})


def existing(name, command, error, setup=None, note="", names=""):
    """A case whose file is already in the corpus and is not written here (fuzz/: what
    the fuzzers found, kept byte for byte)."""
    assert os.path.isfile(os.path.join(HERE, name)), name
    CASES.append({"name": name, "file": name, "command": command, "error": error, "setup": setup or "", "note": note, "names": names, "warnings": []})


def replace(command, old, new):
    return [new if w == old else w for w in command]


def with_args(command, *args):
    return command + list(args)


# ------------------------------------------------------------------ valid inputs
GOOD = os.path.join(HERE, "good")
os.makedirs(GOOD, exist_ok=True)
with open(os.path.join(GOOD, "pose.txt"), "w") as f:
    f.write("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
with open(os.path.join(GOOD, "box.obj"), "w") as f:
    # A wall 4 m ahead of the identity camera, and a floor.
    f.write("v -4 -3 4\nv 4 -3 4\nv 4 3 4\nv -4 3 4\nv -4 1.5 0\nv 4 1.5 0\nv 4 1.5 8\nv -4 1.5 8\n")
    f.write("f 1 2 3\nf 1 3 4\nf 5 6 7\nf 5 7 8\n")
with open(os.path.join(GOOD, "trajectory.kitti.txt"), "w") as f:
    for z in (0.0, 0.5, 1.0):
        f.write(f"1 0 0 0 0 1 0 0 0 0 1 {z}\n")

TRI = "v 0 0 4\nv 1 0 4\nv 0 1 4\n"

# ------------------------------------------------------------------ OBJ
case("obj/nan_vertex.obj", "v 0 0 4\nv nan 0 4\nv 0 1 4\nf 1 2 3\n", RENDER_VIEW, "not finite")
case("obj/inf_vertex.obj", "v 0 0 4\nv 1 inf 4\nv 0 1 4\nf 1 2 3\n", RENDER_VIEW, "not finite")
case("obj/index_out_of_range.obj", TRI + "f 1 2 9\n", RENDER_VIEW, "out of range")
case("obj/negative_index_out_of_range.obj", TRI + "f -1 -2 -9\n", RENDER_VIEW, "out of range")
case("obj/face_of_2_vertices.obj", TRI + "f 1 2\nf 1 2 3\n", RENDER_VIEW, "OK", warnings=["skipped 1 face of fewer than 3 vertices"],
     note="refused whole until issue 34: real exports have such faces; skipped and counted")
ring = "".join(f"v {__import__('math').cos(k * 0.0314159):.6f} {__import__('math').sin(k * 0.0314159):.6f} 4\n" for k in range(200))
case("obj/face_of_200_vertices.obj", ring + "f " + " ".join(str(k + 1) for k in range(200)) + "\n", RENDER_VIEW, "OK",
     note="valid: a 200-gon is fan-triangulated and renders")
case("obj/empty.obj", "", RENDER_VIEW, "no usable triangles: the file has no faces")
case("obj/truncated.obj", "v 0 0 4\nv 1 0 4\nv 0 1", RENDER_VIEW, "line 3")
case("obj/lines_only.obj", TRI + "l 1 2 3\n", RENDER_VIEW, "no usable triangles: the file has no faces (ignored 1 line (l) and point (p) element)",
     note="a polyline of three points is not a triangle")
case("obj/far_coordinates.obj", "v 1e9 0 4\nv 1e9 1 4\nv 1e9 0 5\nf 1 2 3\n", RENDER_VIEW, "coarser than 8 mm")
case("obj/not_utf8.obj", b"v 0 0 4\n\xff\xfe\x00v 1 0 4\nf 1 2 3\n", RENDER_VIEW, "not UTF-8")
case("obj/huge_line.obj", "v 0 0 4 " + "9" * 60000 + "x\n" + TRI + "f 1 2 3\n", RENDER_VIEW, "bytes in all",
     note="the error quotes 80 characters of a 60 kB line, not all of it")
case("obj/folder.obj/.gitkeep", "", replace(RENDER_VIEW, "{file}", "{file_dir}"), "is a folder")
case("obj/colour_out_of_range.obj", "v 0 0 4 2 0 0\nv 1 0 4 0 0 0\nv 0 1 4 0 0 0\nf 1 2 3\n", RENDER_VIEW, "outside [0, 1]")
case("obj/bad_material.obj", "mtllib bad_material.mtl\n" + TRI + "usemtl red\nf 1 2 3\n", RENDER_VIEW, "needs three numbers", names="bad_material.mtl",
     note="the OBJ is fine; its material file is not, and the error names that")
case("obj/bad_material.mtl", "newmtl red\nKd 1 0\n", RENDER_VIEW[:3] + ["{dir}/bad_material.obj"] + RENDER_VIEW[4:], "bad_material.mtl",
     note="read through obj/bad_material.obj")

# Untidy real-world OBJ: each loads (render-view succeeds) and says what it skipped.
def grid(n, z=4):
    """An n × n grid of vertices 1 m apart at depth z, and its quads as `f` lines."""
    v = "".join(f"v {x - n // 2} {y - n // 2} {z}\n" for y in range(n) for x in range(n))
    f = "".join(f"f {y * n + x + 1} {y * n + x + 2} {(y + 1) * n + x + 2} {(y + 1) * n + x + 1}\n" for y in range(n - 1) for x in range(n - 1))
    return v, f
GV, GF = grid(5)
HALF = GF.index("\n", len(GF) // 2) + 1  # the quads' first half, whole lines
case("obj/faces_of_2_vertices_among_good.obj", GV + GF[:HALF] + "f 1 2\nf 7 8\nf 3 4\nf 9\nf 10 15\n" + GF[HALF:], RENDER_VIEW, "OK",
     warnings=["skipped 5 faces of fewer than 3 vertices"], note="as a widely distributed building model has 201 of them among 124 990 faces")
case("obj/repeated_vertex.obj", GV + GF + "f 1 2 2 7\nf 1 1 2\nf 3 4 9 3\nf 5 5 5\n", RENDER_VIEW, "OK",
     warnings=["skipped 2 faces that repeat a vertex (fewer than 3 distinct vertices)", "kept 2 faces that repeat a vertex, without the repeats"],
     note="a triangle written as a quad (1 2 2 7) keeps its three distinct vertices")
case("obj/zero_area_face.obj", GV + GF + "f 1 2 3\nv 0 0 4\nf 26 13 1\nf 7 8 9 14\n", RENDER_VIEW, "OK",
     warnings=["skipped 3 zero-area triangles"], note="1 2 3 and 7 8 9 lie on a row of the grid (the quad keeps its half 7 9 14); vertex 26 is where vertex 13 is")
case("obj/lines_and_points.obj", GV + "l 1 2 3 4 5\np 1 25\n" + GF + "l 21 22\n", RENDER_VIEW, "OK", warnings=["ignored 3 line (l) and point (p) elements"])
case("obj/unknown_statements.obj", "# Exported by a modeller\no building\ng walls\ns 1\nmg 0\n" + GV + "vp 0.5 0.5\ncstype bezier\ndeg 3\n" + GF + "s off\nbevel off\n",
     RENDER_VIEW, "OK", warnings=['ignored 4 unknown statements (first: line 31: "vp 0.5 0.5")'], note="o, g, s and mg mean nothing for a triangle mesh and pass without a word")
case("obj/missing_mtl.obj", "mtllib building.mtl\n" + GV + "usemtl brick\n" + GF, RENDER_VIEW, "OK",
     warnings=["material library building.mtl not found: faces without vertex colours are grey"])
case("obj/vertex_colours_and_negative_indices.obj",
     "".join(f"v {x} {y} 4 {(x + 2) / 4:.2f} {(y + 2) / 4:.2f} 0.5\n" for y in range(-2, 3) for x in range(-2, 3)) + "f -25 -24 -19 -20\nvt 0 0\nvn 0 0 -1\nf -1/-1/-1 -2/1/1 -7//-1\n",
     RENDER_VIEW, "OK", note="used as such tools use them: colours from v lines, indices counted back from the last vertex; nothing to warn about")
case("obj/bom_crlf_and_comments.obj", ("\ufeff# made on Windows\n" + GV.replace("\n", " # a vertex\n") + GF).replace("\n", "\r\n"), RENDER_VIEW, "OK",
     note="a byte-order mark, CRLF line ends and comments after statements")
case("obj/only_degenerate_faces.obj", GV + "f 1 2\nf 1 2 3\nf 4 4 5\n", RENDER_VIEW,
     "no usable triangles: 0 of 3 faces had 3 distinct vertices and non-zero area (skipped 1 face of fewer than 3 vertices; skipped 1 face that repeats a vertex",
     note="nothing to render is still an error")
case("obj/nan_colour.obj", "v 0 0 4 nan 0 0\nv 1 0 4 0 0 0\nv 0 1 4 0 0 0\nf 1 2 3\n", RENDER_VIEW, "line 1 (vertex 1): colour [NaN, 0.0, 0.0] is outside [0, 1]")
case("obj/index_not_a_number.obj", GV + GF + "f 1 2 x7\n", RENDER_VIEW, 'line 42 (face 17): vertex index "x7" is not a whole number')

# Untrusted files (docs/reliability.md): a material library is read only from the mesh's
# folder, only a regular file, and its name is only ever a path.
case("obj/mtllib_outside_the_folder.obj", "mtllib ../../../../../../etc/passwd\n" + GV + "usemtl brick\n" + GF, RENDER_VIEW, "OK",
     warnings=["material library ../../../../../../etc/passwd not read (expected a path inside the mesh's folder: relative, without `..`)"],
     note="a mesh from elsewhere must not make mvrefine read other files, nor quote them in an error")
case("obj/mtllib_a_device.obj", "mtllib /dev/zero\n" + GV + "usemtl brick\n" + GF, RENDER_VIEW, "OK",
     warnings=["material library /dev/zero not read (expected a path inside the mesh's folder"], note="read whole before, it never ended")
case("obj/mtllib_a_folder.obj", "mtllib folder.obj\n" + GV + "usemtl brick\n" + GF, RENDER_VIEW, "OK",
     warnings=["material library folder.obj not read (", "is a folder; expected a material library file"], note="obj/folder.obj/ is a folder: only a regular file is read")
case("obj/mtllib_shell_command.obj", "mtllib $(touch${IFS}pwned)`touch${IFS}pwned`.mtl\n" + GV + "usemtl brick\n" + GF, RENDER_VIEW, "OK",
     warnings=["material library $(touch${IFS}pwned)`touch${IFS}pwned`.mtl not found"], note="a name is a name: mvrefine runs nothing")

# ------------------------------------------------------------------ PLY
HEAD = "ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\nproperty float z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
def ply_ascii(vertices, faces, nv=None, nf=None):
    text = HEAD.format(fmt="ascii", nv=len(vertices) if nv is None else nv, nf=len(faces) if nf is None else nf)
    text += "".join(" ".join(str(c) for c in v) + "\n" for v in vertices)
    text += "".join(f"{len(f)} " + " ".join(str(i) for i in f) + "\n" for f in faces)
    return text
def ply_binary(vertices, faces, nv=None, nf=None):
    head = HEAD.format(fmt="binary_little_endian", nv=len(vertices) if nv is None else nv, nf=len(faces) if nf is None else nf).encode()
    body = b"".join(struct.pack("<3f", *v) for v in vertices)
    body += b"".join(struct.pack("<B", len(f)) + struct.pack(f"<{len(f)}i", *f) for f in faces)
    return head + body
V3 = [(0, 0, 4), (1, 0, 4), (0, 1, 4)]
case("ply/ascii_nan.ply", ply_ascii([(0, 0, 4), ("nan", 0, 4), (0, 1, 4)], [(0, 1, 2)]), RENDER_VIEW, "Line 11")
case("ply/binary_nan.ply", ply_binary([(0, 0, 4), (float("nan"), 0, 4), (0, 1, 4)], [(0, 1, 2)]), RENDER_VIEW, "not finite")
case("ply/binary_inf.ply", ply_binary([(0, 0, 4), (0, float("inf"), 4), (0, 1, 4)], [(0, 1, 2)]), RENDER_VIEW, "not finite")
case("ply/binary_truncated.ply", ply_binary(V3, [(0, 1, 2)])[:-7], RENDER_VIEW, "truncated")
case("ply/header_2e31_vertices.ply", ply_binary(V3, [(0, 1, 2)], nv=2**31), RENDER_VIEW, "vertex",
     note="the count is checked against the bytes present before anything is allocated")
case("ply/face_count_2e32_minus_1.ply", ply_binary(V3, [(0, 1, 2)], nf=2**32 - 1), RENDER_VIEW, "face")
case("ply/face_index_out_of_range.ply", ply_ascii(V3, [(0, 1, 7)]), RENDER_VIEW, "out of range")
case("ply/missing_z.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0\n1 0\n0 1\n3 0 1 2\n", RENDER_VIEW, "z")
case("ply/empty.ply", "", RENDER_VIEW, "PLY")
case("ply/bad_magic.ply", "plx\nformat ascii 1.0\nend_header\n", RENDER_VIEW, "PLY")
case("ply/list_of_200_truncated.ply", ply_binary(V3, [])[:-0 or None].replace(b"element face 0", b"element face 1") + b"\xc8" + struct.pack("<3i", 0, 1, 2), RENDER_VIEW, "truncated",
     note="a face claims 200 indices and the file ends after 3")
case("ply/red_out_of_range.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty float red\nproperty float green\nproperty float blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 4 2 0 0\n1 0 4 0 0 0\n0 1 4 0 0 0\n3 0 1 2\n", RENDER_VIEW, "colour")
case("ply/point_cloud.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 4\n1 0 4\n0 1 4\n", RENDER_VIEW, "point cloud")

# Untidy real-world PLY: each loads and says what it skipped (extra properties, either
# byte order and any integer list types are simply read).
PACK = {"char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h", "ushort": "H", "uint16": "H",
        "int": "i", "int32": "i", "uint": "I", "uint32": "I", "float": "f", "float32": "f", "double": "d", "float64": "d"}
def ply(fmt, elements):
    """`elements`: (name, properties, rows); a property is "TYPE NAME" or "list COUNT ITEM NAME",
    a row one value per property (a Python list for a list property)."""
    head = f"ply\nformat {fmt} 1.0\ncomment written by tests/bad_inputs/generate.py\n"
    body = b""
    order = ">" if fmt == "binary_big_endian" else "<"
    for name, props, rows in elements:
        head += f"element {name} {len(rows)}\n" + "".join(f"property {p}\n" for p in props)
        for row in rows:
            if fmt == "ascii":
                body += (" ".join(f"{len(v)} " + " ".join(map(str, v)) if isinstance(v, list) else str(v) for v in row) + "\n").encode()
                continue
            for p, v in zip(props, row):
                t = p.split()
                if t[0] == "list":
                    body += struct.pack(order + PACK[t[1]], len(v)) + struct.pack(order + PACK[t[2]] * len(v), *v)
                else:
                    body += struct.pack(order + PACK[t[0]], v)
    return (head + "end_header\n").encode() + body
GRID = [(x - 2, y - 2, 4) for y in range(5) for x in range(5)]
QUADS = [[y * 5 + x, y * 5 + x + 1, (y + 1) * 5 + x + 1, (y + 1) * 5 + x] for y in range(4) for x in range(4)]
XYZ = ["float x", "float y", "float z"]
def faces(props, rows):
    return ("face", props, rows)
case("ply/binary_big_endian.ply", ply("binary_big_endian", [
        ("vertex", ["double x", "double y", "double z", "float nx", "float ny", "float nz", "uchar red", "uchar green", "uchar blue", "float confidence"],
         [(*p, 0, 0, -1, 40 * k % 256, 128, 200, 0.9) for k, p in enumerate(GRID)]),
        faces(["list uchar int vertex_indices", "uchar flags"], [(q, 1) for q in QUADS])]), RENDER_VIEW, "OK",
     note="extra vertex and face properties are ignored without a word")
case("ply/list_ushort_uint.ply", ply("binary_little_endian", [("vertex", XYZ, GRID), faces(["list ushort uint vertex_indices"], [(q,) for q in QUADS])]), RENDER_VIEW, "OK")
case("ply/list_int8_uint16_big_endian.ply", ply("binary_big_endian", [("vertex", ["float32 x", "float32 y", "float32 z"], GRID),
                                                                   faces(["list int8 uint16 vertex_indices"], [(q,) for q in QUADS])]), RENDER_VIEW, "OK",
     note="the sized aliases of the types")
STRIPS = [sum(([(y + 1) * 5 + x, y * 5 + x] for x in range(5)), []) for y in range(4)]
case("ply/tristrips.ply", ply("binary_little_endian", [("vertex", XYZ, GRID), ("tristrips", ["list int int vertex_indices"], [(sum((s + [-1] for s in STRIPS), [])[:-1],)])]),
     RENDER_VIEW, "OK", note="one list of four strips over the grid's rows, -1 between them; every other triangle turned over")
case("ply/extra_elements.ply", ply("ascii", [("vertex", XYZ + ["float s", "float t", "uchar alpha"], [(*p, 0.5, 0.5, 255) for p in GRID]),
                                             ("edge", ["int vertex1", "int vertex2"], [(0, 1), (1, 2)]), faces(["list uchar int vertex_indices"], [(q,) for q in QUADS]),
                                             ("material", ["float shine"], [(0.5,)])]), RENDER_VIEW, "OK",
     warnings=['ignored elements other than vertex, face and tristrips: "edge" (2), "material" (1)'])
case("ply/untidy_faces.ply", ply("binary_little_endian", [("vertex", XYZ, GRID), faces(["list uchar int vertex_indices"], [(q,) for q in QUADS] + [([0, 1],), ([2],), ([0, 0, 1],), ([5, 6, 6, 11],), ([0, 1, 2],)])]),
     RENDER_VIEW, "OK", warnings=["skipped 2 faces of fewer than 3 vertices", "skipped 1 face that repeats a vertex (fewer than 3 distinct vertices)",
                                  "kept 1 face that repeats a vertex, without the repeats", "skipped 1 zero-area triangle"])
case("ply/only_degenerate_faces.ply", ply_ascii(GRID, [(0, 1), (0, 1, 2), (3, 3, 4)]), RENDER_VIEW, "no usable triangles: 0 of 3 faces had 3 distinct vertices and non-zero area")
case("ply/face_list_of_floats.ply", ply("ascii", [("vertex", XYZ, GRID), faces(["list uchar float vertex_indices"], [([0.0, 1.0, 6.0],)])]), RENDER_VIEW,
     "element `face`: property `vertex_indices` is `list uchar float`; expected a list of integers")

# ------------------------------------------------------------------ pose files (render-view --pose)
POSE_CMD = replace(replace(RENDER_VIEW, "{file}", "{good}/box.obj"), "{good}/pose.txt", "{file}")
case("pose/fifteen_numbers.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n", POSE_CMD, "exactly 16 numbers")
case("pose/nan.txt", "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", POSE_CMD, "finite")
case("pose/not_a_rotation.txt", "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", POSE_CMD, "not orthonormal")
case("pose/reflection.txt", "-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", POSE_CMD, "reflection")
case("pose/far.txt", "1 0 0 1e9\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", POSE_CMD, "coarser than 8 mm")
case("pose/last_row.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", POSE_CMD, "last row")

# ------------------------------------------------------------------ trajectories (render --trajectory)
TRAJ_CMD = replace(RENDER, "{good}/trajectory.kitti.txt", "{file}")
ID = "1 0 0 {x} 0 1 0 0 0 0 1 {z}\n"
case("trajectory/nan.kitti.txt", ID.format(x=0, z=0) + ID.format(x="nan", z=1), TRAJ_CMD, "finite number")
case("trajectory/inf.kitti.txt", ID.format(x=0, z=0) + ID.format(x=0, z="inf"), TRAJ_CMD, "finite number")
case("trajectory/not_a_rotation.kitti.txt", ID.format(x=0, z=0) + "1 0.5 0 0 0 1 0 0 0 0 1 1\n", TRAJ_CMD, "not orthonormal")
case("trajectory/one_pose.kitti.txt", ID.format(x=0, z=0), TRAJ_CMD, "one pose")
case("trajectory/eleven_fields.kitti.txt", ID.format(x=0, z=0) + "1 0 0 0 0 1 0 0 0 0 1\n", TRAJ_CMD, "line 2")
case("trajectory/1e300.kitti.txt", ID.format(x=0, z=0) + ID.format(x="1e300", z=0), TRAJ_CMD, "coarser than 8 mm")
case("trajectory/1e9_apart.kitti.txt", ID.format(x=0, z=0) + ID.format(x="1e9", z=0), TRAJ_CMD, "coarser than 8 mm")
case("trajectory/empty.kitti.txt", "# only a comment\n", TRAJ_CMD, "no poses")
case("trajectory/repeated_timestamps.tum.txt", "1.0 0 0 0 0 0 0 1\n1.0 0 0 1 0 0 0 1\n", TRAJ_CMD, "repeats")
case("trajectory/unsorted_timestamps.tum.txt", "2.0 0 0 0 0 0 0 1\n1.0 0 0 1 0 0 0 1\n", TRAJ_CMD, "is before")
case("trajectory/far.tum.txt", "1.0 0 0 0 0 0 0 1\n2.0 4294967296 0 0 0 0 0 1\n", TRAJ_CMD, "coarser than 8 mm", note="found by tests/fuzz after the merge: TUM positions went unchecked")
case("trajectory/not_unit_quaternion.tum.txt", "1.0 0 0 0 0 0 0 1\n2.0 0 0 1 0 0 0 3\n", TRAJ_CMD, "unit quaternion")
case("trajectory/not_numbers.kitti.txt", ID.format(x=0, z=0) + "a b c d e f g h i j k l\n", TRAJ_CMD, "finite number")

# ------------------------------------------------------------------ rigs (render --rig)
RIG_CMD = with_args(RENDER, "--rig", "{file}")
def rig_view(name="front", fx=20.0, width=32, height=24, rotation="[[1, 0, 0], [0, 1, 0], [0, 0, 1]]", translation="[0, 0, 0]"):
    return f'[[view]]\nname = "{name}"\nrotation = {rotation}\ntranslation = {translation}\nintrinsics = {{ fx = {fx}, fy = {fx}, cx = 15.5, cy = 11.5, width = {width}, height = {height} }}\n'
RIG = 'pose_frame = "camera"\n'
case("rig/huge_image.toml", RIG + rig_view(width=100000, height=100000), RIG_CMD, "expected 1 to 16384 pixels")
case("rig/zero_focal.toml", RIG + rig_view(fx=0.0), RIG_CMD, "focal length")
case("rig/not_a_rotation.toml", RIG + rig_view(rotation="[[1, 0, 0], [0, 2, 0], [0, 0, 1]]"), RIG_CMD, "not orthonormal")
case("rig/duplicate_names.toml", RIG + rig_view() + rig_view(), RIG_CMD, "must be unique")
case("rig/unknown_field.toml", RIG + rig_view() + "colour = 3\n", RIG_CMD, "unknown field")
case("rig/no_views.toml", RIG, RIG_CMD, "view")
case("rig/nan_translation.toml", RIG + rig_view(translation="[0, nan, 0]"), RIG_CMD, "translation")
case("rig/name_with_a_path.toml", RIG + rig_view(name="../../../../tmp/escape"), RIG_CMD, "it names the view's files",
     note="view files are named after the rig's views (views/000000_NAME_p0.lq.exr): a name must not lead a write out of --out")

# ------------------------------------------------------------------ dataset index.json (eval --data)
VIEW_ENTRY = {"location": 0, "view": 0, "view_name": "front", "perturbation": 0, "split": "train",
              "intrinsics": {"fx": 20.0, "fy": 20.0, "cx": 15.5, "cy": 11.5, "width": 32, "height": 24},
              "world_from_camera": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
              "lq_file": "views/000000_front_p0.lq.exr", "hq_file": "views/000000_front_p0.hq.exr"}
def index(**changes):
    d = {"format": "mvrefine-dataset-1", "lq_mesh": "lq.obj", "hq_mesh": "hq.obj", "trajectory": "t.kitti.txt",
         "rig": {"pose_frame": "camera", "view": [{"name": "front", "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, 0],
                                                   "intrinsics": VIEW_ENTRY["intrinsics"]}]},
         "sampling": {"spacing": 0.65, "perturbations": 0, "max_translation": 0.1, "max_rotation_degrees": 2.0, "seed": 0},
         "near": 0.1, "far": 200.0, "locations": 1, "views": [dict(VIEW_ENTRY)]}
    view = changes.pop("view", {})
    d.update(changes)
    d["views"] = [dict(v, **view) for v in d["views"]]
    return json.dumps(d, indent=1)
IDX = "index:index.json"
case("index/not_json.json", "{ this is not json", EVAL, "not a dataset index", setup=IDX)
case("index/wrong_format.json", index(format="mvrefine-dataset-0"), EVAL, "field `format`", setup=IDX)
case("index/path_outside_the_dataset.json", index(view={"lq_file": "../../../etc/passwd"}), EVAL, "inside the dataset folder", setup=IDX)
case("index/location_out_of_range.json", index(view={"location": 5}), EVAL, "past the index", setup=IDX)
case("index/near_beyond_far.json", index(near=300.0), EVAL, "near", setup=IDX)
case("index/no_views.json", index(views=[]), EVAL, "at least one view", setup=IDX)
case("index/pose_not_rigid.json", index(view={"world_from_camera": [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}), EVAL, "world_from_camera", setup=IDX)
case("index/zero_width.json", index(view={"intrinsics": dict(VIEW_ENTRY["intrinsics"], width=0)}), EVAL, "width", setup=IDX)
case("index/absolute_view_file.json", index(view={"lq_file": "/dev/zero"}), EVAL, "expected a path inside the dataset folder", setup=IDX)
ESCAPE = "a/../../../../tmp/escape"
case("index/view_name_with_a_path.json",
     index(rig={"pose_frame": "camera", "view": [{"name": ESCAPE, "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, 0], "intrinsics": VIEW_ENTRY["intrinsics"]}]},
           view={"view_name": ESCAPE}),
     EVAL, "it names the view's files", setup=IDX, note="eval names its previews after the views (previews/000000_NAME.png)")

# ------------------------------------------------------------------ safetensors
def safetensors(tensors, metadata=None, header_len=None, extra=b""):
    """tensors: list of (name, dtype, shape, bytes) laid out in order, or with explicit offsets as a 5th item."""
    header, data, offset = {}, b"", 0
    for t in tensors:
        name, dtype, shape, blob = t[:4]
        offsets = t[4] if len(t) > 4 else [offset, offset + len(blob)]
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": offsets}
        data += blob
        offset += len(blob)
    if metadata is not None:
        header["__metadata__"] = metadata
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text) if header_len is None else header_len) + text + data + extra
def f32(values):
    return struct.pack(f"<{len(values)}f", *values)
def u32(values):
    return struct.pack(f"<{len(values)}I", *values)
H, W = 16, 16  # small: every check here comes before the preset's size is compared
def forward_input(poses=None, features_dtype="F32", ids_shape=None, extra=()):
    k = [72.0, 0, 71.5, 0, 72.0, 23.5, 0, 0, 1]
    pose = poses or [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    feats = f32([0.1] * (8 * H * W)) if features_dtype == "F32" else struct.pack(f"<{8 * H * W}d", *([0.1] * (8 * H * W)))
    return [("features", features_dtype, [1, 1, 8, H, W], feats), ("ids", "U32", ids_shape or [1, 1, 1, H, W], u32([1] * (H * W) * (2 if ids_shape else 1))),
            ("K", "F32", [1, 1, 3, 3], f32(k)), ("poses", "F32", [1, 1, 4, 4], f32(pose))] + list(extra)
FWD = ["mvrefine", "forward", "--weights", "{weights}", "--input", "{file}", "--out", "{out}/out.safetensors"]
case("safetensors/forward_header_past_end.safetensors", safetensors(forward_input(), header_len=1 << 40), FWD, "safetensors")
case("safetensors/forward_overlapping_offsets.safetensors",
     safetensors([("features", "F32", [1, 1, 8, H, W], f32([0.1] * (8 * H * W)), [0, 8 * H * W * 4]), ("ids", "U32", [1, 1, 1, H, W], b"", [0, H * W * 4])]),
     FWD, "safetensors")
def duplicate_names():
    """Two tensors named `K` in one header (JSON allows a repeated key; one would be lost)."""
    blob = f32([1.0] * 9)
    header = ('{"K": {"dtype": "F32", "shape": [1, 1, 3, 3], "data_offsets": [0, 36]}, '
              '"K": {"dtype": "F32", "shape": [1, 1, 3, 3], "data_offsets": [36, 72]}}').encode()
    header += b" " * (-len(header) % 8)
    return struct.pack("<Q", len(header)) + header + blob + blob
case("safetensors/forward_duplicate_names.safetensors", duplicate_names(), FWD, "`K`")
case("safetensors/forward_missing_ids.safetensors", safetensors([t for t in forward_input() if t[0] != "ids"]), FWD, "`ids`")
case("safetensors/forward_nan_pose.safetensors", safetensors(forward_input(poses=[1, 0, 0, float("nan"), 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])), FWD, "poses")
case("safetensors/forward_pose_not_rigid.safetensors", safetensors(forward_input(poses=[3, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])), FWD, "poses")
case("safetensors/forward_features_f64.safetensors", safetensors(forward_input(features_dtype="F64")), FWD, "features")
case("safetensors/forward_ids_other_batch.safetensors", safetensors(forward_input(ids_shape=[2, 1, 1, H, W])), FWD, "ids")
case("safetensors/forward_unknown_tensor.safetensors", safetensors(forward_input(extra=[("colour", "F32", [1], f32([1]))])), FWD, "unknown tensors")
case("safetensors/forward_truncated.safetensors", safetensors(forward_input())[:5000], FWD, "safetensors")
EXPORT = ["mvrefine", "export", "--weights", "{file}", "--out", "{out}/w.safetensors"]
case("safetensors/checkpoint_not_safetensors.safetensors", "this is a text file\n", EXPORT, "safetensors")
case("safetensors/checkpoint_no_metadata.safetensors", safetensors([("x", "F32", [1], f32([1]))]), EXPORT, "metadata")
case("safetensors/checkpoint_header_past_end.safetensors", safetensors([("x", "F32", [1], f32([1]))], header_len=10**6), EXPORT, "header length")
case("safetensors/checkpoint_wrong_format.safetensors", safetensors([("x", "F32", [1], f32([1]))], metadata={"format": "x" * 500}), EXPORT, "bytes in all")
REFINE = ["mvrefine", "refine", "--mesh", "{good}/box.obj", "--trajectory", "{good}/trajectory.kitti.txt", "--weights", "{file}", "--out", "{out}/refined"]
def truncated_weights():
    """The shipped weights' header with only the first 4 kB of their data."""
    blob = open(os.path.join(HERE, "..", "..", "weights", "tiny-street.safetensors"), "rb").read()
    (n,) = struct.unpack("<Q", blob[:8])
    return blob[: 8 + n + 4096]
case("safetensors/refine_weights_truncated.safetensors", truncated_weights(), REFINE, "truncated")
case("safetensors/export_weights_truncated.safetensors", truncated_weights(), EXPORT, "truncated")
def huge_shape_weights():
    """The shipped weights with their first tensor's shape set to 2^32 × 2^32 (its data as it was)."""
    blob = open(os.path.join(HERE, "..", "..", "weights", "tiny-street.safetensors"), "rb").read()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n])
    first = next(k for k in header if k != "__metadata__")
    header[first]["shape"] = [2**32, 2**32]
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + blob[8 + n :]
case("safetensors/checkpoint_shape_2e64.safetensors", huge_shape_weights(), EXPORT, "not a complete safetensors file",
     note="a shape is checked against the bytes present and the model's before anything is allocated")

# ------------------------------------------------------------------ configs
EXPERIMENT = ["mvrefine", "experiment", "--config", "{file}", "--out", "{out}/exp"]
TRAIN = "[train]\npreset = \"tiny\"\nsteps = 2\nlocations = 1\nviews = 1\nval_every = 1\ncheckpoint_every = 1\nseed = 0\n"
RUNS = '[[run]]\nname = "baseline"\naggregation = "none"\ntransform = "off"\n'
case("config/experiment_unknown_field.toml", "[data]\nlength = 5.0\nlenght = 6.0\n" + TRAIN + RUNS, EXPERIMENT, "unknown field")
case("config/experiment_no_runs.toml", "[data]\nlength = 5.0\n" + TRAIN, EXPERIMENT, "run")
case("config/experiment_duplicate_runs.toml", "[data]\nlength = 5.0\n" + TRAIN + RUNS + RUNS, EXPERIMENT, "baseline")
case("config/experiment_zero_steps.toml", "[data]\nlength = 5.0\n" + TRAIN.replace("steps = 2", "steps = 0") + RUNS, EXPERIMENT, "steps")
case("config/experiment_not_toml.toml", "[data\nlength = ", EXPERIMENT, "experiment")
case("config/experiment_run_name_with_a_path.toml", "[data]\nlength = 5.0\n" + TRAIN + RUNS.replace('"baseline"', '"../../../../tmp/escape"'), EXPERIMENT,
     "expected a unique name of letters, digits, - and _", note="runs are written to runs/NAME: a name must not lead a write out of --out")
TRAIN_RESUME = ["mvrefine", "train", "--resume", "{out}/run"]
RUN = ('data = "/nonexistent"\npreset = "tiny"\naggregation = "none"\ntransform = "off"\nsteps = 10\nlocations = 1\nviews = 1\nval_every = 5\n'
       'checkpoint_every = 5\nseed = 0\noutput_init = "zero"\nlr_start = 0.0001\nlr_end = 0.000005\nlr_steps = 120000\nclip_norm = 80.0\n')
case("config/train_unknown_field.toml", RUN + "foo = 1\n", TRAIN_RESUME, "unknown field", setup="run:config.toml")
case("config/train_bad_preset.toml", RUN.replace('"tiny"', '"huge"'), TRAIN_RESUME, "huge", setup="run:config.toml")
case("config/train_zero_views.toml", RUN.replace("views = 1", "views = 0"), TRAIN_RESUME, "views", setup="run:config.toml")
case("config/train_nan_lr.toml", RUN.replace("lr_start = 0.0001", "lr_start = nan"), TRAIN_RESUME, "lr_start", setup="run:config.toml")
case("config/train_data_elsewhere.toml", RUN.replace('data = "/nonexistent"', 'data = "/"'), TRAIN_RESUME, "index.json", setup="run:config.toml", names="index.json",
     note="a run reads the data its config names, wherever that is (the config is the user's); it writes only into the run's folder, here nothing")
SYNTH = ["mvrefine", "synth", "--config", "{file}", "--out", "{out}/street"]
COMPARE_RUNS = ["mvrefine", "compare-runs", "{out}/run"]
METRICS_HEADER = "step,total,data,gradient,consistency,regulariser,lr,grad_norm,seconds,val_imae,val_irmse,val_thacc1.05,val_thacc1.15,val_thacc1.25,val_thacc1.56,val_thacc1.95\n"
case("config/metrics_no_validation_columns.csv", "step,total,seconds\n1,0.5,3.0\n", COMPARE_RUNS, "no column `val_imae`", setup="run:metrics.csv")
case("config/metrics_not_a_number.csv", METRICS_HEADER + "1,0.1,0,0,0,0,0.0001,1,3.0,0.02,0.05,seven,0.8,0.9,0.95,0.99\n", COMPARE_RUNS, "`val_thacc1.05`", setup="run:metrics.csv")
case("config/synth_1e8_blobs.toml", "[degradation]\nfloating_blobs = 100000000\n", SYNTH, "floating_blobs")
case("config/synth_unknown_field.toml", "lenght = 30.0\n", SYNTH, "unknown field")
case("config/synth_negative_length.toml", "length = -5.0\n", SYNTH, "length")
case("config/synth_huge_mesh.toml", "length = 5000.0\nmax_edge = 0.02\n", SYNTH, "million triangles")
case("config/synth_1e9_smoothing.toml", "[degradation]\nsmoothing_iterations = 1000000000\n", SYNTH, "smoothing_iterations")

# ------------------------------------------------------------------ golden cases (kernel-test --golden)
def npy(shape, values, descr="<f4"):
    header = "{'descr': '%s', 'fortran_order': False, 'shape': (%s), }" % (descr, "".join(f"{d}," for d in shape))
    header += " " * (-(len(header) + 11) % 64) + "\n"
    fmt = "f" if descr == "<f4" else "I"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + struct.pack(f"<{len(values)}{fmt}", *values)
GOLDEN = ["kernel-test", "--golden", "{file_dir}"]
def golden(name, spec, arrays, error, note=""):
    for fname, blob in arrays.items():
        case(f"golden/{name}/{fname}", blob, None, None)
        CASES.pop()
    case(f"golden/{name}/case.json", json.dumps(spec), GOLDEN, error, note=note)
X = {"x.npy": npy([1, 4, 2, 2], [0.5] * 16), "y.npy": npy([1, 1, 4, 4], [0.5] * 16)}
golden("pixel_shuffle_huge_factor", {"op": "pixel_shuffle", "params": {"factor": 4294967296}, "inputs": {"x": "x.npy"}, "outputs": {"y": "y.npy"}}, X, "factor",
       note="r·r wrapped to 0 in a release build, then divided by it")
golden("unknown_param", {"op": "pixel_shuffle", "params": {"factor": 2, "factr": 2}, "inputs": {"x": "x.npy"}, "outputs": {"y": "y.npy"}}, X, "unknown param `factr`")
golden("tolerance_not_a_number", {"op": "pixel_shuffle", "params": {"factor": 2}, "inputs": {"x": "x.npy"}, "outputs": {"y": "y.npy"}, "tol": {"rel": "tight"}}, X, "tol.rel")
golden("truncated_npy", {"op": "pixel_shuffle", "params": {"factor": 2}, "inputs": {"x": "x.npy"}, "outputs": {"y": "y.npy"}},
       {"x.npy": npy([1, 4, 2, 2], [0.5] * 16)[:-9], "y.npy": X["y.npy"]}, "x.npy")
golden("unknown_op", {"op": "warp_drive", "inputs": {"x": "x.npy"}, "outputs": {"y": "y.npy"}}, X, "unknown op")
golden("array_outside_the_case", {"op": "pixel_shuffle", "params": {"factor": 2}, "inputs": {"x": "../shape_mismatch/x.npy"}, "outputs": {"y": "y.npy"}},
       {"y.npy": X["y.npy"]}, "expected a file inside the case's folder")
golden("shape_mismatch", {"op": "pixel_shuffle", "params": {"factor": 2}, "inputs": {"x": "x.npy"}, "outputs": {"y": "y.npy"}},
       {"x.npy": X["x.npy"], "y.npy": npy([1, 1, 3, 3], [0.5] * 9)}, "shape_mismatch")

# ------------------------------------------------------------------ command-line values (no file)
case("cli/size_zero", None, replace(replace(RENDER_VIEW, "32x24", "0x24"), "{file}", "{good}/box.obj"), "--size")
case("cli/size_huge", None, replace(replace(RENDER_VIEW, "32x24", "100000x24"), "{file}", "{good}/box.obj"), "--size")
case("cli/size_largest_allowed", None, replace(replace(RENDER_VIEW, "32x24", "16384x16384"), "{file}", "{good}/box.obj"), "device memory",
     note="16384×16384 is allowed but does not fit a 2 GiB device: the error says what did not fit")
case("cli/zero_focal_length", None, replace(replace(RENDER_VIEW, "40,40,16,12", "0,40,16,12"), "{file}", "{good}/box.obj"), "focal length")
case("cli/near_beyond_far", None, with_args(replace(RENDER_VIEW, "{file}", "{good}/box.obj"), "--near", "5", "--far", "1"), "near")
case("cli/out_is_a_folder", None, replace(replace(RENDER_VIEW, "{file}", "{good}/box.obj"), "{out}/existing.exr", "{out}"), "is a folder")
case("cli/out_in_a_missing_folder", None, replace(replace(RENDER_VIEW, "{file}", "{good}/box.obj"), "{out}/existing.exr", "{out}/missing/view.exr"), "does not exist")
case("cli/png_in_a_missing_folder", None, with_args(replace(RENDER_VIEW, "{file}", "{good}/box.obj"), "--png", "{out}/missing/p.png"), "does not exist",
     note="the EXR it would have replaced stays as it was")
case("cli/render_zero_spacing", None, with_args(RENDER, "--spacing", "0"), "spacing")
case("cli/render_spacing_1e-9", None, with_args(RENDER, "--spacing", "1e-9"), "more than 1000000 locations")
case("cli/render_huge_perturbations", None, replace(RENDER, "0", "1000000000"), "perturbations")
case("cli/render_near_beyond_far", None, with_args(RENDER, "--near", "5", "--far", "1"), "near")
case("cli/render_zero_locations", None, with_args(RENDER, "--locations", "0"), "--locations 0")
case("cli/render_out_in_a_missing_folder", None, replace(RENDER, "{out}/data", "{out}/missing/data"), "does not exist")
case("cli/render_bad_mesh_writes_nothing", None, replace(RENDER, "{good}/box.obj", "{here}/obj/nan_vertex.obj"), "not finite",
     note="render used to write index.json and views/ before it had read the meshes")
case("cli/demo_zero_locations", None, ["mvrefine", "demo", "--locations", "0", "--out", "{out}/demo"], "--locations 0")
case("cli/compare_bad_mesh", None, ["mvrefine", "compare-meshes", "--reference", "{good}/box.obj", "--mesh", "{here}/obj/index_out_of_range.obj"], "out of range")
case("cli/render_untidy_mesh_warns_once", None, with_args(replace(RENDER, "{good}/box.obj", "{here}/obj/face_of_2_vertices.obj"), "--locations", "1"), "OK",
     warnings=["face_of_2_vertices.obj: skipped 1 face of fewer than 3 vertices"], note="the same file as --lq and --hq: its warning once")
case("cli/compare_untidy_meshes", None, ["mvrefine", "compare-meshes", "--reference", "{here}/obj/zero_area_face.obj", "--mesh", "{here}/ply/untidy_faces.ply", "--samples", "2000"], "OK",
     warnings=["zero_area_face.obj: skipped 3 zero-area triangles", "untidy_faces.ply: skipped 2 faces of fewer than 3 vertices"])
GOOD_REFINE = replace(REFINE, "{file}", "{weights}")
case("cli/refine_one_pose_trajectory", None, replace(GOOD_REFINE, "{good}/trajectory.kitti.txt", "{here}/trajectory/one_pose.kitti.txt"), "one pose")
case("cli/refine_bad_mesh", None, replace(GOOD_REFINE, "{good}/box.obj", "{here}/ply/header_2e31_vertices.ply"), "header_2e31_vertices.ply")
case("cli/refine_out_in_a_missing_folder", None, replace(GOOD_REFINE, "{out}/refined", "{out}/missing/refined"), "does not exist")
case("cli/refine_out_is_a_file", None, replace(GOOD_REFINE, "{out}/refined", "{out}/existing.exr"), "existing.exr")
case("cli/compare_seen_from_bad_trajectory", None, ["mvrefine", "compare-meshes", "--reference", "{good}/box.obj", "--mesh", "{good}/box.obj", "--seen-from", "{here}/trajectory/nan.kitti.txt"], "nan.kitti.txt")
case("cli/compare_seen_from_bad_rig", None, ["mvrefine", "compare-meshes", "--reference", "{good}/box.obj", "--mesh", "{good}/box.obj", "--seen-from", "{good}/trajectory.kitti.txt", "--rig", "{here}/rig/zero_focal.toml"], "zero_focal.toml")
case("cli/device_memory_cap", None, replace(RENDER_VIEW, "{file}", "{good}/box.obj"), "MVREFINE_DEVICE_MEMORY", setup="env:MVREFINE_DEVICE_MEMORY=4K",
     note="an allocation past the cap is an error naming the tensor, never an abort")


# ------------------------------------------------------------------ EXR views (a dataset's first view, read by eval)
def exr_cases():
    try:
        import numpy as np
        import OpenEXR
    except ImportError:
        print("numpy or OpenEXR missing: the EXR cases' files are left as they are", file=sys.stderr)
        return
    import tempfile
    names = ["idepth", "R", "G", "B", "normal.X", "normal.Y", "normal.Z", "area"]
    def write(channels, h=48, w=144):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "v.exr")
            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            OpenEXR.File(header, {k: v for k, v in channels.items()}).write(path)
            return open(path, "rb").read()
    def view(h=48, w=144, drop=(), float_ids=False, nan=False):
        ch = {n: np.full((h, w), 0.25, dtype=np.float32) for n in names if n not in drop}
        if nan:
            ch["idepth"][3, 5] = np.nan
        if "id" not in drop:
            ch["id"] = np.full((h, w), 7, dtype=np.float32 if float_ids else np.uint32)
        return write(ch, h, w)
    good = view()
    return [("exr/missing_id_channel.exr", view(drop=("id",)), "missing EXR channel `id`"),
            ("exr/id_as_float.exr", view(float_ids=True), "expected u32 samples"),
            ("exr/nan_idepth.exr", view(nan=True), "expected finite values"),
            ("exr/truncated.exr", good[: len(good) // 2], "not a readable EXR"),
            ("exr/not_an_exr.exr", b"P6\n1 1\n255\n\x00\x00\x00", "not a readable EXR"),
            ("exr/wrong_size.exr", view(h=10, w=10), "size 10x10"),
            ("exr/huge_data_window.exr", huge_window(good, 2**30), "not a readable EXR"),
            ("exr/data_window_2e20.exr", huge_window(good, 2**20), "expected at most 16384 on a side")]


def huge_window(exr, side):
    """A valid EXR whose dataWindow claims side × side pixels."""
    key = b"dataWindow\x00box2i\x00" + struct.pack("<i", 16)
    at = exr.index(key) + len(key)
    return exr[:at] + struct.pack("<4i", 0, 0, side, side) + exr[at + 16:]


EXR_CASES = exr_cases()
if EXR_CASES is not None:
    for name, blob, error in EXR_CASES:
        case(name, blob, EVAL, error, setup="dataset:first-lq")

# ------------------------------------------------------------------ fuzz/ (tests/fuzz/; fuzz/README.md)
# The inputs the fuzzers found, through the command that reads each.
GOLDEN_CASE = ["kernel-test", "--golden", "{out}/golden"]
existing("fuzz/ply_format_line_of_1200_digits.ply", RENDER_VIEW, "not a valid PLY header")
existing("fuzz/obj_normal_index_below_i32.obj", RENDER_VIEW, 'normal index "-2147483649" is out of range')
existing("fuzz/experiment_locations_overflow.toml", EXPERIMENT, "locations × views")
existing("fuzz/dataset_index_width_4294967295.json", EVAL, "expected 1 to 16384 pixels", setup=IDX)
existing("fuzz/dataset_index_file_outside.json", EVAL, "expected a path inside the dataset folder", setup=IDX)
existing("fuzz/exr_window_beyond_file.exr", EVAL, "cannot come from a file of", setup="dataset:first-lq")
existing("fuzz/exr_side_over_16384.exr", EVAL, "expected at most 16384 on a side", setup="dataset:first-lq")
existing("fuzz/golden_case_long_file_name.json", GOLDEN_CASE, "bytes, expected at most 255", setup="golden:case.json")
for npy_file, error in [("npy_shape_overflow.npy", "sides multiply past 2^64"), ("npy_strides_overflow.npy", "sides multiply past 2^64"),
                        ("npy_nested_header.npy", "nests brackets 17 deep")]:
    existing(f"fuzz/{npy_file}", GOLDEN_CASE, error, setup="golden:x.npy")


def toml_string(s):
    return json.dumps(s, ensure_ascii=False)


with open(os.path.join(HERE, "cases.toml"), "w") as f:
    f.write("# The bad-input corpus: every case's file (relative to this folder; none for a\n"
            "# command-line case), the command that reads it, and a fragment its error must\n"
            "# contain (\"OK\": a valid input that must succeed, printing the `warnings`\n"
            "# listed and no other about its file). Written by generate.py;\n"
            "# run by tests/bad_inputs.rs. Placeholders: README.md.\n")
    for c in CASES:
        f.write("\n[[case]]\n")
        f.write(f"name = {toml_string(c['name'])}\n")
        if c["file"]:
            f.write(f"file = {toml_string(c['file'])}\n")
        f.write("command = [" + ", ".join(toml_string(w) for w in c["command"]) + "]\n")
        f.write(f"error = {toml_string(c['error'])}\n")
        if c["setup"]:
            f.write(f"setup = {toml_string(c['setup'])}\n")
        if c["names"]:
            f.write(f"names = {toml_string(c['names'])}\n")
        if c["warnings"]:
            f.write("warnings = [" + ", ".join(toml_string(w) for w in c["warnings"]) + "]\n")
        if c["note"]:
            f.write(f"note = {toml_string(c['note'])}\n")
print(f"{len(CASES)} cases, {sum(1 for c in CASES if c['file'])} with a file")
