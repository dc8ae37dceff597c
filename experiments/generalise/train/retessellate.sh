#!/usr/bin/env bash
# The scenes of the second varied-streets run (docs/weights.md, "Generalisation"): the
# five varied streets as synth writes them, each again with its low-quality mesh
# re-tessellated by meshoptimizer's decimation (the surface kept within 1–5 cm), and two
# more streets whose low-quality mesh is the high-quality one decimated (nearly exact).
# The network cannot then read synth's degradation from the tessellation alone (the
# `area` and normal channels), and sees decimated meshes that are right.
#
#   experiments/generalise/train/retessellate.sh SCENES_DIR    (with mvrefine on PATH or $MVREFINE_BIN)
#
# Writes SCENES_DIR/street-{1..5} (synth), street-{1..5}-retessellated, street-{6,7}-decimated.
# Noise, bulges, holes and the range limit of `degrade` stay off: the unseen pairs of
# tools/generalise keep the only use of that recipe.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out="${1:?usage: retessellate.sh SCENES_DIR}"
mv_() { "${MVREFINE_BIN:-mvrefine}" "$@"; }
decimate() { # MESH TRAJECTORY KEEP ERROR SEED OUT
  mv_ degrade --mesh "$1" --trajectory "$2" --keep-fraction "$3" --decimation-error "$4" --seed "$5" \
    --max-range 1000 --bulges 0 --holes 0 --noise-base 0 --noise-per-metre 0 --out "$6" >/dev/null
}
mkdir -p "$out"
keep=(0 0.3 0.5 0.4 0.6 0.35) error=(0 0.02 0.04 0.01 0.03 0.05)
for i in 1 2 3 4 5; do
  s="$out/street-$i" r="$out/street-$i-retessellated"
  [ -f "$s/lq.obj" ] || mv_ synth --out "$s" --config "$here/street-$i.toml" >/dev/null
  if [ ! -f "$r/lq.ply" ]; then
    mkdir -p "$r" && cp "$s/hq.obj" "$s/trajectory.kitti.txt" "$r/"
    decimate "$s/lq.obj" "$s/trajectory.kitti.txt" "${keep[$i]}" "${error[$i]}" "$i" "$r/lq.ply"
  fi
done
for i in 6 7; do
  s="$out/street-$i-decimated"
  if [ ! -f "$s/lq.ply" ]; then
    mv_ synth --out "$s" --config "$here/street-$i.toml" >/dev/null
    rm "$s/lq.obj"
    decimate "$s/hq.obj" "$s/trajectory.kitti.txt" "$([ $i = 6 ] && echo 0.5 || echo 0.3)" "$([ $i = 6 ] && echo 0.02 || echo 0.04)" "$i" "$s/lq.ply"
  fi
done
