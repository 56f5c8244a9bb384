#!/usr/bin/env bash
# Rebuild the shipped model zoo (checkpoints/zoo/awac_zoo) from committed code:
# run the demo pipeline on a synthetic preset, then register the final models
# (trained on every participant) of its participant-split fit-apm runs,
# Husformer and LF-LSTM, and the trained allocator policy. This script is the
# one place that says what the shipped zoo holds.
#
#   checkpoints/zoo/build_zoo.sh --root DIR [--preset default] [--seed 0]
#                                [--zoo ZOO_DIR] [--no-demo]
#
#   --root DIR    the demo's artifact root (created, or reused: stages whose
#                 artifacts exist and verify are skipped)
#   --preset P    synthetic cohort preset (default: default); the models are
#                 named synthetic-P-husformer, synthetic-P-lflstm and
#                 synthetic-P-allocator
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
        -h|--help) sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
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
wanted = ("fit-apm (participant)", "fit-apm lflstm (participant)", "train-allocator")
missing = [label for label in wanted if label not in artifacts]
if missing:
    sys.exit(f"build_zoo.sh: the demo in {folder} ran no {', '.join(missing)} "
             "(made by an older awac: run without --no-demo)")
# Paths relative to the demo's root (ROOT/reports/demo), or absolute.
print(*(folder.parents[1] / artifacts[label] for label in wanted))
PY
)"
read -r husformer lflstm allocator <<< "$paths"

# No --fold: the final model, trained on every participant for the median of
# the folds' best epochs; the folds' scores are its cross-validated estimate.
"$awac" zoo add-apm "$husformer" --name "synthetic-$preset-husformer" --zoo "$zoo" --overwrite
"$awac" zoo add-apm "$lflstm" --name "synthetic-$preset-lflstm" --zoo "$zoo" --overwrite
"$awac" zoo add-allocator "$allocator" --name "synthetic-$preset-allocator" --zoo "$zoo" --overwrite
for name in husformer lflstm allocator; do
    "$awac" zoo check "synthetic-$preset-$name" --zoo "$zoo"
done
"$awac" zoo list --zoo "$zoo"
