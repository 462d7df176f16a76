"""The progress bar in a Jupyter notebook (issue 11): a cell runs a violation-rate search in an ipykernel
kernel, executed by nbclient, and the bar must arrive on the cell's stderr, redraw itself with carriage
returns, and be blanked by ``clear()``; nothing else goes to stdout.

The kernel is this interpreter's own (ipykernel's built-in spec, ``sys.executable``): no kernel spec the
user or the system installed is looked at.
"""

from __future__ import annotations

import ast
import copy
import os
import re
import sys
from pathlib import Path

import pytest

import nnverify

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "examples" / "tiny" / "policy.onnx"
PROPS = ROOT / "examples" / "tiny" / "props.yaml"
SLOW = "right_wall_never_right"  # with precision 0 it is never decided: the search runs to the timeout

BAR = re.compile(r"\r(" + SLOW + r" +\[[#-]{30}\] +\d+\.\d\d% resolved +\d+ boxes +\d+\.\ds) *")  # ljust-padded
CLEAR = re.compile(r"\r( +)\r\Z")

SETUP = "import sys, nnverify\nsys.executable, nnverify.__file__"
CELL = f"""\
bar = nnverify.ProgressBar()
options = nnverify.VerifyOptions(timeout=2.5, precision=0.0, jobs=1)
report = nnverify.check_file({str(MODEL)!r}, {str(PROPS)!r}, options, progress=bar.for_property)
bar.clear()
print("properties:", len(report.results))
"""


def rendered(text: str) -> str:
    """What a terminal shows: the text after a carriage return overwrites the line from its start."""
    lines = []
    for line in text.split("\n"):
        screen = ""
        for piece in line.split("\r"):
            screen = piece + screen[len(piece):]
        lines.append(screen)
    return "\n".join(lines)


def streams(outputs, name: str) -> str:
    return "".join(o["text"] for o in outputs if o["output_type"] == "stream" and o["name"] == name)


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """Runs the notebook once; gives (cells as executed, raw outputs of the bar cell, kernel argv)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import AsyncKernelManager

    tmp = tmp_path_factory.mktemp("notebook")
    with pytest.MonkeyPatch.context() as env:
        # the kernel inherits these: no user profile (its startup files could print), no user runtime dir,
        # and the nnverify this process imports (pytest puts the checkout on sys.path, the kernel would not)
        env.setenv("IPYTHONDIR", str(tmp / "ipython"))
        env.setenv("JUPYTER_RUNTIME_DIR", str(tmp / "runtime"))
        env.setenv("PYTHONPATH", str(ROOT), prepend=os.pathsep)
        # no kernel directories: "python3" falls to ipykernel's built-in spec, which runs sys.executable
        km = AsyncKernelManager(kernel_name="python3", kernel_spec_manager=KernelSpecManager(kernel_dirs=[]))
        nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(SETUP), nbformat.v4.new_code_cell(CELL)])
        raw = {}

        def keep_raw(cell, cell_index, **_):  # called before the streams are coalesced
            raw[cell_index] = copy.deepcopy(cell.outputs)

        client = nbclient.NotebookClient(
            nb, km=km, timeout=120, startup_timeout=120, coalesce_streams=True, on_cell_executed=keep_raw,
            resources={"metadata": {"path": str(tmp)}})
        client.execute()
    return nb.cells, raw[1], km.kernel_spec.argv


def test_the_kernel_is_this_interpreter_with_this_nnverify(executed):
    cells, _, argv = executed
    assert argv[0] == sys.executable
    (result,) = [o for o in cells[0].outputs if o["output_type"] == "execute_result"]
    # (IPython pretty-prints the tuple, across lines when the paths are long: compare values, not text)
    assert ast.literal_eval(result["data"]["text/plain"]) == (sys.executable, nnverify.__file__)


def test_the_bar_redraws_on_stderr_and_clear_blanks_it(executed):
    _, outputs, _ = executed
    assert [o["output_type"] for o in outputs if o["output_type"] != "stream"] == []
    assert streams(outputs, "stdout") == "properties: 3\n"  # the bar writes nothing on stdout
    err = streams(outputs, "stderr")
    draws = BAR.findall(err)
    assert draws, f"no bar on stderr: {err!r}"
    assert "% resolved" in draws[-1] and "\r" in err
    # stderr holds the redraws, each after a carriage return, then the clear(), and nothing else
    clear = CLEAR.search(err)
    assert clear, f"clear() was not written last: {err[-200:]!r}"
    assert BAR.sub("", err[:clear.start()]) == ""
    assert len(clear.group(1)) >= max(map(len, draws))  # the blanks cover the whole bar
    # read as a terminal would: the latest redraw alone before clear(), then only blanks
    assert rendered(err[:clear.start()]).rstrip() == draws[-1]
    assert rendered(err).strip() == ""


def test_coalesced_output_keeps_no_bar(executed):
    """nbclient's coalescing of streams, as an executed notebook is saved: one stderr output,
    the carriage returns resolved, only the blanks of clear() left."""
    cells, _, _ = executed
    outputs = cells[1].outputs
    assert [(o["output_type"], o["name"]) for o in outputs] == [("stream", "stdout"), ("stream", "stderr")]
    assert outputs[0]["text"] == "properties: 3\n"
    assert outputs[1]["text"].strip() == "" and SLOW not in outputs[1]["text"]
