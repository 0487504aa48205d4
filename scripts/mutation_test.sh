#!/usr/bin/env bash
# Mutation testing of selfsrpe/evaluation/ with mutmut (pinned in requirements.lock through the
# `dev` extra; configuration in pyproject.toml's [tool.mutmut]): every mutant of the evaluation code
# is run against the fast metric tests only (tests/selfsrpe/test_metrics.py, test_box_iou.py,
# test_nocs_reference.py, test_average_precision*.py, test_errors.py, test_legacy_nocs_iou.py,
# test_boxes.py), then the score and the
# surviving mutants are printed.
#
# Mutated: the metric modules (average_precision, box_iou, boxes, errors, legacy_nocs_iou; the
# [tool.mutmut] only_mutate list). runner.py, report.py, figures.py and provenance.py are
# orchestration, reports and plots: they are covered by the end-to-end tests
# (tests/selfsrpe/test_evaluation.py generates a small dataset: 23 s a run, so 776 mutants would
# take about 2.5 h on 2 workers), not by mutation testing.
#
#   bash scripts/mutation_test.sh                         # all the metric modules
#   bash scripts/mutation_test.sh box_iou errors          # only the mutants of these modules
#   MUTMUT_JOBS=4 bash scripts/mutation_test.sh           # workers (default 2)
#   .venv/bin/mutmut show NAME                            # the diff of one mutant
#
# Work and results are kept in mutants/ (git-ignored): a re-run only runs mutants whose code or
# tests changed; `rm -rf mutants` for a clean run. The score is killed / (killed + survived +
# no tests + timeout + suspicious) over the selected modules, with timeouts counted as killed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PYOPENGL_PLATFORM=egl

# test_nocs_reference.py reads its golden fixtures from shared/ or ../shared beside the repository
# root; inside mutants/ that root is mutants/, so link the fixtures there (else those tests skip).
for shared in ../shared shared; do
    if [ -d "$shared/fixtures/nocs_reference" ] && [ ! -e mutants/shared ]; then
        mkdir -p mutants && ln -s "$(cd "$shared" && pwd)" mutants/shared
    fi
done

names=()
for module in "$@"; do names+=("selfsrpe.evaluation.${module%.py}.*"); done
jobs=${MUTMUT_JOBS:-2}

# mutmut exits non-zero when mutants survive; the score below is the result.
.venv/bin/mutmut run --max-children "$jobs" "${names[@]}" || true

.venv/bin/python - "${names[@]}" <<'PY'
import fnmatch
import sys
from pathlib import Path

from mutmut.mutation.data import SourceFileMutationData
from mutmut.stats import status_by_exit_code
from mutmut.utils.file_utils import walk_mutatable_files

patterns = sys.argv[1:] or ["selfsrpe.evaluation.*"]
counts, survivors = {}, []
for path in walk_mutatable_files():
    if not (Path("mutants") / (str(path) + ".meta")).exists():
        continue
    data = SourceFileMutationData(path=path)
    data.load()
    for name, code in data.exit_code_by_key.items():
        if not any(fnmatch.fnmatch(name, p) for p in patterns):
            continue
        status = status_by_exit_code[code]
        counts[status] = counts.get(status, 0) + 1
        if status not in ("killed", "timeout", "skipped"):
            survivors.append((status, name))
tested = sum(n for s, n in counts.items() if s != "skipped")
killed = counts.get("killed", 0) + counts.get("timeout", 0)
print("[mutation] " + ", ".join(f"{s}: {n}" for s, n in sorted(counts.items())))
print(f"[mutation] score {killed}/{tested} = {100 * killed / max(tested, 1):.1f}% of {', '.join(patterns)}")
for status, name in sorted(survivors):
    print(f"[mutation] {status:>12}  {name}")
PY
