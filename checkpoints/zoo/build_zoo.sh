#!/usr/bin/env bash
# Rebuild the shipped model zoo (checkpoints/zoo/awac_zoo) from committed code:
# run the demo pipeline on a synthetic preset, then register the participant-
# split fit-apm model of fold 0 and the trained allocator policy.
#
#   checkpoints/zoo/build_zoo.sh --root DIR [--preset default] [--seed 0]
#                                [--zoo ZOO_DIR] [--no-demo]
#
#   --root DIR    the demo's artifact root (created, or reused: stages whose
#                 artifacts exist and verify are skipped)
#   --preset P    synthetic cohort preset (default: default); the models are
#                 named synthetic-P-husformer and synthetic-P-allocator
#   --seed S      the demo's seed (default 0)
#   --zoo DIR     zoo folder to write (default: the source tree's
#                 checkpoints/zoo/awac_zoo, i.e. the zoo that ships)
#   --no-demo     do not run the demo; take its artifacts from an existing
#                 DIR/reports/demo (written by `awac demo --root DIR`)
#
# AWAC=/path/to/awac selects the executable (default: the repository's
# .venv/bin/awac when present, else awac on PATH). See docs/zoo.md.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
awac="${AWAC:-}"
if [[ -z "$awac" ]]; then
    if [[ -x "$repo/.venv/bin/awac" ]]; then awac="$repo/.venv/bin/awac"; else awac="awac"; fi
fi
python="$(dirname "$(command -v "$awac")")/python"
[[ -x "$python" ]] || python="python3"

root="" preset="default" seed="0" zoo="$repo/checkpoints/zoo/awac_zoo" run_demo=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --root) root="$2"; shift 2 ;;
        --preset) preset="$2"; shift 2 ;;
        --seed) seed="$2"; shift 2 ;;
        --zoo) zoo="$2"; shift 2 ;;
        --no-demo) run_demo=0; shift ;;
        -h|--help) sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "build_zoo.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
[[ -n "$root" ]] || { echo "build_zoo.sh: --root DIR is required (see --help)" >&2; exit 2; }

if [[ "$run_demo" == 1 ]]; then
    "$awac" demo --preset "$preset" --seed "$seed" --root "$root"
fi

# The demo's closing artifact names every stage's artifact; check it was made
# for this preset and seed, so the zoo never ships another cohort's models.
paths="$("$python" - "$root/reports/demo" "$preset" "$seed" <<'PY'
import json, sys
from pathlib import Path
from mocas_tools.artifacts import verify
folder, preset, seed = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
try:
    manifest = verify(folder, "demo")
except Exception as err:
    sys.exit(f"build_zoo.sh: {err} (run without --no-demo)")
if manifest["params"] != {"preset": preset, "seed": seed}:
    sys.exit(f"build_zoo.sh: {folder} is the demo of {manifest['params']}, "
             f"not preset={preset} seed={seed}")
artifacts = json.loads((folder / "summary.json").read_text())["artifacts"]
print(artifacts["fit-apm (participant)"], artifacts["train-allocator"])
PY
)"
read -r apm allocator <<< "$paths"

"$awac" zoo add-apm "$apm" --fold 0 --name "synthetic-$preset-husformer" --zoo "$zoo" --overwrite
"$awac" zoo add-allocator "$allocator" --name "synthetic-$preset-allocator" --zoo "$zoo" --overwrite
"$awac" zoo check "synthetic-$preset-husformer" --zoo "$zoo"
"$awac" zoo check "synthetic-$preset-allocator" --zoo "$zoo"
"$awac" zoo list --zoo "$zoo"
