"""One writer (issue #25): no module of cosim writes a file except cosim.writer, but for the writes
listed in ALLOWED, none of which lands in a run or sweep folder, each with its reason.

The write sites are read from the source with ast: calls of the os, shutil and tempfile functions
that create, change or remove files, pathlib's writing methods, ``open`` with a writing mode, the
encoders that write to a file object (``write_table``, ``savefig``, ``save``) and ``write_atomic``
(cosim's cache writer).  A new one fails this test until it goes through cosim.folders.Folder (or,
if it does not write into a run or sweep folder, is entered here with its reason).
"""

import ast
import functools
from pathlib import Path

import cosim

PACKAGE = Path(cosim.__file__).resolve().parent

OS_WRITES = {"open", "replace", "rename", "renames", "remove", "unlink", "rmdir", "mkdir", "makedirs", "symlink",
             "link", "truncate", "ftruncate", "pwrite", "write", "mkfifo", "chmod"}
SHUTIL_WRITES = {"copy", "copy2", "copyfile", "copytree", "move", "rmtree"}
TEMPFILE_WRITES = {"mkstemp", "mkdtemp", "NamedTemporaryFile", "TemporaryDirectory", "TemporaryFile"}
PATH_WRITES = {"write_bytes", "write_text", "touch", "symlink_to", "hardlink_to", "unlink", "mkdir", "rmdir",
               "chmod"}
ENCODER_WRITES = {"write_table", "write_csv", "savefig", "extract", "extractall", "write_atomic"}

IN_MEMORY = "encodes into memory (a BytesIO or pyarrow buffer); the bytes go to Folder.write"

#: (module, function) -> why it may write without the writer.  cosim.writer and cosim.folders.Folder
#: are the writer and are not listed.
ALLOWED = {
    ("cosim/fmu/sandbox.py", "_write"): "the child's own uid/gid maps and setgroups in /proc/self, inside its namespaces",
    ("cosim/fmu/sandbox.py", "_bind"): "mount points of the sandbox's view, in the child's private tmpfs root",
    ("cosim/fmu/sandbox.py", "_build_view"): "the sandbox's view: folders of the child's private tmpfs root",
    ("cosim/fmu/sandbox.py", "lock_down"): "the FMU's private temporary folder inside the sandbox",
    ("cosim/fmu/sandbox.py", "probe"): "a scratch folder for the sandbox probe (cosim inspect), removed after",
    ("cosim/bench.py", "bench_analyze"): "a benchmark's temporary folder for the runs it times",
    ("cosim/scratch.py", "make"): "a temporary folder of cosim's own (an FMU's or .ssp's extraction, an isolated "
                                  "child's, sweep workers'), never in a run or sweep folder",
    ("cosim/scratch.py", "remove"): "removes such a temporary folder",
    ("cosim/scratch.py", "remove_all"): "removes them all at exit and on the watchdog's hard exit",
    ("cosim/folders.py", "_check_writable_place"): "makes the run or sweep folder itself (and its parents) before "
                                                   "the writer opens it O_NOFOLLOW",
    ("cosim/sweep.py", "_materialise"): "a shipped file in cosim's cache on a cluster worker (write_atomic)",
    ("cosim/fmu/system.py", "shipment"): "a packed .ssp in cosim's cache (write_atomic)",
    ("cosim/fmu/build.py", "_compile"): "builds a bundled FMU in a temporary build folder of cosim's cache",
    ("cosim/fmu/build.py", "_locked"): "the build cache's own lock file",
    ("cosim/fmu/build.py", "seal"): "the checksum seal of a cached build",
    ("cosim/fmu/build.py", "build_fmu"): "publishes a built FMU into cosim's cache",
    ("cosim/fmu/native.py", "_compile"): "the native stepping library in cosim's cache",
    ("cosim/fmu/archive.py", "safe_extract"): "extracts an FMU archive into a temporary folder of its own",
    ("cosim/fmu/log.py", "LogRing.__init__"): "the FMU log's memory-mapped ring in the temporary working folder",
    ("cosim/bench.py", "c_driver"): "the benchmark's temporary folder",
    ("cosim/bench.py", "bench_startup"): "the benchmark's temporary folder",
    ("cosim/bench.py", "bench_logging"): "the benchmark's temporary folder",
    ("cosim/bench.py", "bench_sweep"): "the benchmark's temporary folder",
    ("cosim/cli.py", "main"): "opens /dev/null for a closed stdout",
    ("cosim/watchdog.py", "stop_signals"): "a wake-up byte to the watchdog's pipe",
    ("cosim/watchdog.py", "_watch"): "a wake-up byte to the watchdog's pipe",
    ("cosim/recipe.py", "write_reference_markdown"): "regenerates the recipe reference in the docs (a developer "
                                                     "command), not a run",
    ("cosim/log.py", "RerunLog._start"): "the rerun SDK writes run.rrd in the recording process, at the path "
                                         "Folder.child_path checked (Folder.open_for_child is its fd-based successor)",
    ("cosim/log.py", "log_sweep"): "the same for sweep.rrd",
    ("cosim/chart.py", "semilog_png"): IN_MEMORY,
    ("cosim/results.py", "encode_trial"): IN_MEMORY,
    ("cosim/results.py", "encode_metrics"): IN_MEMORY,
    ("cosim/results.py", "plot_png"): IN_MEMORY,
    ("cosim/export.py", "trial_parquet"): IN_MEMORY + " (cosim export's, via cosim.export.OutputFolder)",
    ("cosim/export.py", "metrics_parquet"): IN_MEMORY + " (cosim export's, via cosim.export.OutputFolder)",
    ("cosim/manual.py", "_next_input_files"): IN_MEMORY,
    ("cosim/results.py", "null_z"): IN_MEMORY,
    ("cosim/sweep.py", "_job_file"): IN_MEMORY,
    ("cosim/sweep.py", "_write_outputs"): IN_MEMORY,
}

#: the writer itself
WRITER = ("cosim/writer.py",)


def _write_call(call: ast.Call) -> str | None:
    func = call.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    owner = func.value.id if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) else None
    if owner == "os" and name in OS_WRITES:
        if name == "open" and not _opens_for_writing(call):
            return None
        return f"os.{name}"
    if owner == "shutil" and name in SHUTIL_WRITES:
        return f"shutil.{name}"
    if name in TEMPFILE_WRITES:
        return name
    if isinstance(func, ast.Attribute) and name in PATH_WRITES and owner not in ("os", "shutil"):
        return f".{name}"
    if name in ENCODER_WRITES:
        return name
    if isinstance(func, ast.Attribute) and name == "save" and (call.args or call.keywords) and \
            not any(k.arg == "sync" for k in call.keywords):
        return ".save"         # an image or a recording saved to a file (Folder.save takes no file)
    if isinstance(func, ast.Name) and name == "open":
        mode = call.args[1] if len(call.args) > 1 else next((k.value for k in call.keywords if k.arg == "mode"), None)
        if mode is not None and (not isinstance(mode, ast.Constant) or any(c in str(mode.value) for c in "wax+")):
            return "open"
    return None


def _opens_for_writing(call: ast.Call) -> bool:
    flags = call.args[1] if len(call.args) > 1 else None
    names = {n.attr for n in ast.walk(flags) if isinstance(n, ast.Attribute)} if flags is not None else set()
    return bool(names & {"O_WRONLY", "O_RDWR", "O_CREAT", "O_TRUNC", "O_APPEND"}) or not names


@functools.cache
def write_sites() -> dict[tuple[str, str], list[str]]:
    sites: dict[tuple[str, str], list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        module = path.relative_to(PACKAGE.parent).as_posix()

        def walk(node, scope):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    walk(child, [*scope, child.name])
                    continue
                if isinstance(child, ast.Call) and (what := _write_call(child)):
                    key = (module, ".".join(scope[:2]) or "<module>")
                    sites.setdefault(key, []).append(f"{what} (line {child.lineno})")
                walk(child, scope)

        walk(ast.parse(path.read_text(), str(path)), [])
    return sites


def test_no_module_writes_a_file_but_the_writer_and_the_listed_sites():
    sites = write_sites()
    assert any(module == "cosim/writer.py" for module, _ in sites)         # the walk sees the writer's writes
    unexpected = sorted(f"{module}:{function}: {', '.join(calls)}" for (module, function), calls in sites.items()
                        if module not in WRITER and (module, function) not in ALLOWED
                        and not function.startswith("Folder."))
    assert not unexpected, ("write site(s) outside cosim.writer; write run and sweep folders through "
                            "cosim.folders.Folder, or list a write elsewhere in ALLOWED with its reason:\n"
                            + "\n".join(unexpected))


def test_every_allowed_write_site_still_exists():
    sites = write_sites()
    stale = sorted(f"{m}:{f}" for m, f in ALLOWED if (m, f) not in sites)
    assert not stale, "ALLOWED lists write sites that are gone (remove them): " + ", ".join(stale)


def test_folder_writes_only_through_the_writer():
    """Folder's own methods call cosim.writer, never os or pathlib directly (but its manifest save)."""
    sites = write_sites()
    direct = sorted(f"{f}: {', '.join(calls)}" for (m, f), calls in sites.items()
                    if m == "cosim/folders.py" and f.startswith("Folder."))
    assert not direct, "Folder writes without cosim.writer: " + "; ".join(direct)


def test_the_scan_finds_a_write_it_has_not_seen(tmp_path):
    source = "import os\ndef f(p):\n    with open(p, 'w') as fh:\n        fh.write('x')\n    os.replace(p, p + '1')\n"
    calls = [w for n in ast.walk(ast.parse(source)) if isinstance(n, ast.Call) and (w := _write_call(n))]
    assert sorted(calls) == ["open", "os.replace"]
