#!/usr/bin/env bash
# The MPI build: `mpirun -np N ductmix run` (slabs along x, docs/PARALLEL.md)
# writes the files of the plain binary, byte for byte (bar the wall-clock
# figures of summary.json), at 2 and 3 ranks of 1 thread and 2 ranks of 2
# threads, in 2D and 3D, and the paper's channel (inflow and outflow) at 2
# and 3 ranks, a duct scene at 2 and 3 ranks, and a run killed on 2 ranks and
# resumed on 3; multi-rate stepping, which the slabs do not handle yet, is
# refused with exit code 2 and the reason; `bench mpi --smoke` and
# `bench mpi --reference --smoke` run. Installs OpenMPI and libclang (Debian)
# when missing. Run by .ci/run after the README's test command.
set -euo pipefail
cd "$(dirname "$0")/../.."
if ! dpkg -s openmpi-bin libopenmpi-dev libclang-dev >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq openmpi-bin libopenmpi-dev libclang-dev >/dev/null
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# Both binaries from the one target directory (only the command itself and
# the MPI bindings are built twice).
cargo build --release -q -p ductmix-cli
cp target/release/ductmix "$tmp/ductmix-plain"
cargo build --release -q -p ductmix-cli --features mpi
cp target/release/ductmix "$tmp/ductmix-mpi"
plain=$tmp/ductmix-plain
mpi=$tmp/ductmix-mpi
# OpenMPI on a machine with fewer cores than ranks: oversubscribe, and let an
# idle rank yield its core instead of spinning.
run_mpi() {
    local np=$1; shift
    mpirun --oversubscribe --allow-run-as-root --mca mpi_yield_when_idle 1 -np "$np" "$mpi" "$@"
}
scene=configs/clustering-periodic-2d.toml
same() {
    local a=$1 b=$2 what=$3
    for f in "$a"/*.csv; do
        cmp -s "$f" "$b/$(basename "$f")" || { echo "FAIL: $what: $(basename "$f") differs"; exit 1; }
    done
    python3 - "$a/summary.json" "$b/summary.json" "$what" <<'PY'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
for k in ("wall_time_s", "particle_steps_per_second", "tracer_wall_time_s"):
    a.pop(k, None); b.pop(k, None)
for d in (a, b):
    d.get("mean_flow", {}).pop("factorisation_share", None)
bad = [k for k in set(a) | set(b) if a.get(k) != b.get(k)]
if bad:
    sys.exit(f"FAIL: {sys.argv[3]}: summary.json differs in {sorted(bad)}")
PY
    echo "ok: $what ($(ls "$a"/*.csv | wc -l) tables and the summary identical)"
}
set2d=(--set time.duration=0.003 --set effects.mean_flow.velocity=0.5 --set domain.faces.y_min='"wall"' --set domain.faces.y_max='"wall"')
set3d=(--set dimension=3 --set 'domain.length=[0.0012,0.0004,0.00025]' --set domain.faces.z_min='"periodic"' --set domain.faces.z_max='"periodic"' --set time.duration=0.0015 --set effects.mean_flow.velocity=0.5)
for dim in 2d 3d; do
    if [ $dim = 2d ]; then set=("${set2d[@]}"); else set=("${set3d[@]}"); fi
    "$plain" -q --threads 1 run "$scene" "${set[@]}" --out "$tmp/$dim-plain" >/dev/null
    for cfg in "1 1" "2 1" "3 1" "2 2"; do
        read -r np th <<<"$cfg"
        run_mpi "$np" -q --threads "$th" run "$scene" "${set[@]}" --out "$tmp/$dim-np$np-t$th" >/dev/null
        same "$tmp/$dim-plain" "$tmp/$dim-np$np-t$th" "$dim, mpirun -np $np, $th threads per rank"
    done
done
# The paper's channel: inflow (the reservoir) and outflow, on 2 and 3 ranks.
chan=(--set 'domain.length=[0.004,0.002]' --set time.transits=0.8 --set time.scheme='"fixed"' --set analysis.warmup_transits=0.3 --set analysis.slices=8)
"$plain" -q --threads 1 run configs/quickstart.toml "${chan[@]}" --out "$tmp/chan-plain" >/dev/null
for np in 2 3; do
    run_mpi "$np" -q --threads 1 run configs/quickstart.toml "${chan[@]}" --out "$tmp/chan-np$np" >/dev/null
    same "$tmp/chan-plain" "$tmp/chan-np$np" "channel (inflow, outflow), mpirun -np $np"
done
# A sweep whose cases each take all the ranks.
cat >"$tmp/sweep.toml" <<EOF
base = "$PWD/$scene"
[axes]
seed = [1, 2]
[set]
"time.duration" = 0.001
"effects.mean_flow.velocity" = 0.5
EOF
"$plain" -q --threads 1 sweep run "$tmp/sweep.toml" --out "$tmp/sweep-plain" >/dev/null
run_mpi 2 -q --threads 1 sweep run "$tmp/sweep.toml" --out "$tmp/sweep-np2" >/dev/null
for c in "$tmp"/sweep-plain/cases/*; do
    same "$c" "$tmp/sweep-np2/cases/$(basename "$c")" "sweep case $(basename "$c"), mpirun -np 2"
done
# A crash at any moment leaves a complete checkpoint: a run on 2 ranks that
# writes its checkpoint (one part per rank and an index) every 0.2 s is
# killed (SIGKILL, every rank) after 5 s, resumed on 3 ranks, and ends with
# the files of the plain run that never stopped.
crash=(--set time.duration=0.08 --set effects.mean_flow.velocity=0.5)
"$plain" -q --threads 1 run "$scene" "${crash[@]}" --out "$tmp/crash-plain" >/dev/null 2>&1
run_mpi 2 -q --threads 1 run "$scene" "${crash[@]}" --out "$tmp/crash" --checkpoint-every 0.2 >/dev/null 2>&1 &
launcher=$!
sleep 5
pkill -KILL -f "^$mpi -q --threads 1 run $scene" || true
wait $launcher || true
if [ -f "$tmp/crash/summary.json" ] || [ ! -f "$tmp/crash/checkpoint.bin" ]; then
    echo "FAIL: the run on 2 ranks was not killed mid-run with a checkpoint in place"
    exit 1
fi
parts=$(ls "$tmp/crash" | grep -c '^checkpoint\..*\.part$' || true)
run_mpi 3 -q --threads 1 run --resume "$tmp/crash" >/dev/null 2>&1
same "$tmp/crash-plain" "$tmp/crash" "killed on 2 ranks ($parts checkpoint parts on disk), resumed on 3"
# A duct scene: the k-ε mean flow with a wall, particle-bound tracers,
# collisions, insertion at the local rate and the outflow flux.
duct=(--set 'domain.length=[0.02,0.1]' --set particles.radius=5e-5 --set particles.volume_fraction=0.05
      --set time.transits=1.5 --set time.scheme='"fixed"' --set analysis.warmup_transits=0.5
      --set analysis.slices=4 --set analysis.boxes=5 --set effects.mean_flow.cells_y=24
      --set effects.mean_flow.cells_z=40 --set effects.mean_flow.first_cell=1e-4
      --set effects.collisions.stiffness=1.0 --set effects.collisions.damping=1e-6)
"$plain" -q --threads 1 run configs/duct-wall-2d.toml "${duct[@]}" --out "$tmp/duct-plain" >/dev/null 2>&1
for np in 2 3; do
    run_mpi "$np" -q --threads 1 run configs/duct-wall-2d.toml "${duct[@]}" --out "$tmp/duct-np$np" >/dev/null 2>&1
    same "$tmp/duct-plain" "$tmp/duct-np$np" "duct (k-ε, wall, insertion, outflow flux), mpirun -np $np"
done
# Refused: multi-rate stepping is not split yet (exit 2, the reason named).
set +e
msg=$(run_mpi 2 -q --threads 1 run "$scene" --set time.duration=0.001 --set time.scheme='"multi-rate"' --out "$tmp/refused" 2>&1)
code=$?
set -e
if [ $code -ne 2 ] || ! grep -q "cannot be split over ranks" <<<"$msg"; then
    echo "FAIL: a split multi-rate run was not refused with exit 2 (exit $code): $msg"
    exit 1
fi
echo "ok: multi-rate stepping on 2 ranks is refused (exit $code)"
# The scaling benchmark runs (smoke sizes, oversubscribed: that it works).
out=$("$mpi" bench mpi --smoke --repeat 1)
grep -q "prediction for 1e7 spheres" <<<"$out" || { echo "FAIL: bench mpi --smoke: $out"; exit 1; }
echo "ok: bench mpi --smoke"
# The reference workloads against LAMMPS's recorded figures (20 steps each).
out=$("$mpi" bench mpi --reference --smoke --repeat 1)
grep -q "^3d-phi0.2-U4 " <<<"$out" || { echo "FAIL: bench mpi --reference --smoke: $out"; exit 1; }
echo "ok: bench mpi --reference --smoke"
