"""tools/chain.py's resume: which stages a run before finished, and a resumed run of a toy chain
that runs only the rest (the stages' commands are small Python programs)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import chain  # noqa: E402


def test_finished_before_keeps_a_stage_only_with_its_command_and_its_upstream():
    graph = {
        "a": (["x", "a"], set()),
        "b": (["x", "b"], {"a"}),
        "c": (["x", "c"], {"b"}),
        "d": (["x", "d"], set()),
    }
    record = {"a": ["x", "a"], "b": ["x", "b", "--other"], "c": ["x", "c"], "d": ["x", "d"]}
    # b's command changed: b reruns, and so does c, which needs it, though c's command is the same
    assert chain.finished_before(graph, record) == {"a", "d"}
    assert chain.finished_before(graph, {}) == set()
    assert chain.finished_before(graph, {k: v for k, (v, _) in graph.items()}) == set(graph)


def test_a_resumed_chain_runs_only_the_stages_not_finished(tmp_path, monkeypatch):
    marker = tmp_path / "ran.txt"
    fail = tmp_path / "fail"
    step = (
        "import sys, pathlib; name = sys.argv[1]; "
        f"p = pathlib.Path({str(fail)!r}); "
        "sys.exit(3) if name == 'b' and p.exists() else None; "
        f"open({str(marker)!r}, 'a').write(name + '\\n')"
    )
    graph = {
        "a": ([sys.executable, "-c", step, "a"], set()),
        "b": ([sys.executable, "-c", step, "b"], {"a"}),
        "c": ([sys.executable, "-c", step, "c"], {"b"}),
    }
    monkeypatch.setattr(chain, "steps", lambda *args, **kwargs: graph)
    monkeypatch.setenv("CKMTOOL_NO_PROGRESS", "1")
    out = str(tmp_path / "out")
    fail.write_text("")
    assert chain.main(["--out", out, "--jobs", "1"]) == 3  # b fails: c never starts
    assert marker.read_text().split() == ["a"]
    record = json.loads((tmp_path / "out/logs/chain/done.json").read_text())
    assert set(record) == {"a"}
    fail.unlink()
    assert chain.main(["--out", out, "--jobs", "1", "--resume"]) == 0
    assert marker.read_text().split() == ["a", "b", "c"]  # a was not run again
    timings = json.loads((tmp_path / "out/logs/chain/timings.json").read_text())
    assert timings["resumed_after"] == ["a"] and set(timings["stages_s"]) == {"b", "c"}
    # without --resume the record starts anew and everything runs
    assert chain.main(["--out", out, "--jobs", "1"]) == 0
    assert marker.read_text().split() == ["a", "b", "c", "a", "b", "c"]
