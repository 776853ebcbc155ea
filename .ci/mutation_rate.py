"""Print the kill rate of the last ``mutmut run`` and its surviving mutants (for ``make mutants``).

Reads ``mutmut results --all true`` (one line per mutant, its state last). Mutants not checked yet (a run
cut short) are counted apart, not as survivors.
"""

from __future__ import annotations

import collections
import subprocess
import sys


def main() -> int:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], capture_output=True,
                         text=True, check=False)
    states = collections.Counter()
    survivors = []
    for line in out.stdout.splitlines():
        name, _, state = line.strip().rpartition(": ")
        if not name:
            continue
        states[state] += 1
        if state == "survived":
            survivors.append(name)
    judged = states["killed"] + states["survived"] + states["timeout"]
    if not judged:
        print("error: no mutant has been run yet (make mutants runs them)")
        return 2
    rate = (states["killed"] + states["timeout"]) / judged
    print(f"kill rate {rate:.1%}: {states['killed']} killed, {states['timeout']} timed out, "
          f"{states['survived']} survived, {states['not checked']} not checked")
    for name in survivors:
        print(f"  survived: {name}  (mutmut show {name})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
