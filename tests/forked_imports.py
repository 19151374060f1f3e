"""Many fresh-interpreter import checks at the cost of one interpreter: preload, then one forked child a statement.

Importing torch and the other third-party packages costs seconds in each fresh interpreter. What the import
tests look at is the project's own modules, which no third-party package imports: so one interpreter loads
the ``preload`` packages, checks that none of the ``absent`` top-level packages came with them, and forks a
child for each statement. A child is that fresh interpreter in all but the preloaded packages: it runs its
statement and reports the error it raised (or "") and the top-level packages then loaded.
"""

import json
import subprocess
import sys

SCRIPT = """
import importlib, json, os, sys, traceback
preload, absent, statements = json.loads(sys.argv[1])
def tops():
    return sorted({m.split(".")[0] for m in sys.modules})
for name in preload:
    importlib.import_module(name)
early = sorted(set(tops()) & set(absent))
assert not early, f"the preloaded packages loaded {early}"
results = {}
for statement in statements:
    read, write = os.pipe()
    if os.fork() == 0:
        os.close(read)
        try:
            exec(statement, {})
            error = ""
        except BaseException:
            error = traceback.format_exc()
        with os.fdopen(write, "w") as pipe:
            json.dump({"error": error, "modules": tops()}, pipe)
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as pipe:
        said = pipe.read()
    os.wait()
    results[statement] = json.loads(said) if said else {"error": "the child died without a word", "modules": []}
print(json.dumps(results))
"""


def run_forked(statements: list[str], preload: tuple[str, ...], absent: tuple[str, ...]) -> dict[str, dict]:
    """Each statement's ``{"error": ..., "modules": [...]}``, run in its own child of one fresh interpreter."""
    argument = json.dumps([list(preload), list(absent), statements])
    done = subprocess.run([sys.executable, "-c", SCRIPT, argument], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])
