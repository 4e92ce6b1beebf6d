#!/usr/bin/env bash
# Mutation testing of one module against chosen tests, in a scratch copy (the quick loop while
# writing tests; `make mutate` is the full run: every core module against the whole suite).
#
#   tools/mutate_module.sh drake_calib/estimation/steps.py tests/test_steps.py
#
# The copy (tracked files, uncommitted edits included) goes to $MUTATE_WORK/<module> (default
# mutants-runs/); its pyproject's [tool.mutmut] is narrowed to the module and the tests given
# (default: the whole suite). Runs mutmut niced with $MUTATE_CHILDREN workers (default 2), then
# prints the score table.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
py=${PY:-$root/.venv/bin/python}
module=$1; shift
tests=("$@"); [ ${#tests[@]} -eq 0 ] && tests=(tests/)
work=${MUTATE_WORK:-$root/mutants-runs}/$(echo "$module" | tr / _)
rm -rf "$work"; mkdir -p "$work"
(cd "$root" && git ls-files -z | xargs -0 tar -cf -) | tar -xf - -C "$work"
"$py" - "$work/pyproject.toml" "$module" "${tests[@]}" <<'PYEOF'
import re, sys, json
path, module, tests = sys.argv[1], sys.argv[2], sys.argv[3:]
text = open(path).read()
text = re.sub(r"only_mutate = \[.*?\]", "only_mutate = " + json.dumps([module]), text, flags=re.S)
text = re.sub(r"pytest_add_cli_args_test_selection = \[.*?\]",
              "pytest_add_cli_args_test_selection = " + json.dumps(tests), text, flags=re.S)
open(path, "w").write(text)
PYEOF
cd "$work"
env -u PYTHONPATH nice -n 19 "$py" -m mutmut run --max-children "${MUTATE_CHILDREN:-2}" \
    > mutmut.log 2>&1 || { tail -c 3000 mutmut.log; exit 1; }
"$py" tools/mutation_scores.py --root "$work"
