"""What the reliability test modules share: the in-process CLI, the one-``error:``-line check, the
tiny artifacts the cases reuse (:class:`World`, made once per module by conftest's ``reliability_world`` fixture) and
:class:`Cases`, the registry of one module's ``(id, bad input or fault, behaviour)`` rows and their checks.

The README's Reliability table is generated from the ``CASES`` rows of every ``tests/test_reliability*.py``
(``python tools/readme_blocks.py reliability``), in file-name order.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from cli_args import TINY_DATA, small
from typer.testing import CliRunner

from stages.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
TINY_POLICY = ["--knowledge", "oracle", "--cep", "0", "--episodes", "2", "--n-envs", "2"]
TINY_POLICY += ["--imitation-missions", "0", "--dagger-rounds", "0"]
"""train-policy options of the quickest policy (no warm start)."""
SCENE_HEAD = "size_m: [1000, 1000, 750]\nseed: 0\n"


def leftovers(root: Path) -> set[Path]:
    """Temporary entries (``.tmp-``, ``.old-``, ``*.tmp``) and empty folders under ``root``: what no run
    of a case may leave behind (every case is checked before and after it runs)."""
    found = set()
    for path in root.rglob("*"):
        name = path.name
        if ".tmp-" in name or ".old-" in name or name.endswith(".tmp"):
            found.add(path)
        elif path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
            found.add(path)
    return found


class Cases:
    """One module's cases: ``rows`` ``(id, bad input or fault, behaviour)`` and a check per row."""

    def __init__(self, rows: list[tuple[str, str, str]]):
        self.rows = rows
        self.checks: dict = {}

    def check(self, case_id: str):
        """Register the check of a case (one per row)."""

        def register(func):
            assert case_id not in self.checks, f"two checks for {case_id}"
            self.checks[case_id] = func
            return func

        return register

    def tests(self):
        """``(test_case, test_every_case_has_a_check)`` for the module to bind at top level."""
        ids = [row[0] for row in self.rows]

        @pytest.mark.parametrize("case_id", ids)
        def test_case(reliability_world, case_id):
            before = leftovers(reliability_world.tmp)
            self.checks[case_id](reliability_world)
            left = leftovers(reliability_world.tmp) - before
            assert not left, f"{case_id} left temporary entries or empty folders behind: {sorted(left)}"

        def test_every_case_has_a_check():
            assert len(ids) == len(set(ids))
            assert set(self.checks) == set(ids)

        return test_case, test_every_case_has_a_check


def invoke(args: list[str]):
    return runner.invoke(app, [str(a) for a in args])


def expect_error(args: list[str], *fragments: str, code: int = 2) -> str:
    """Run the CLI; assert exit ``code`` and one ``error:`` line holding every fragment; return it."""
    r = invoke(args)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == code, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output  # no traceback
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


class World:
    """Folders and files shared by the cases (made once, copied where a case changes them)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.params = tmp / "params.yaml"
        shutil.copy(ROOT / "params.yaml", self.params)
        self.data_root = tmp / "data-root"
        r = invoke(["gen-data", *small(self.params, self.data_root), *TINY_DATA])
        assert r.exit_code == 0, r.output
        self.policy_root = tmp / "policy-root"
        os.environ["CKMTOOL_NO_PROGRESS"] = "0"  # this run's bars are checked (progress-ends-at-total)
        try:
            self.data_output = invoke(["gen-data", *small(self.params, tmp / "bars"), *TINY_DATA]).output
            r = invoke(["train-policy", *small(self.params, self.policy_root), *TINY_POLICY])
        finally:
            os.environ["CKMTOOL_NO_PROGRESS"] = "1"
        assert r.exit_code == 0, r.output
        self.policy_output = r.output
        self.n = 0

    def fresh(self) -> Path:
        """A new, non-existent artifacts root."""
        self.n += 1
        return self.tmp / f"out{self.n}"

    def args(self, out: Path | None = None) -> list[str]:
        return small(self.params, out or self.fresh())

    def params_file(self, text: str) -> Path:
        self.n += 1
        path = self.tmp / f"params{self.n}.yaml"
        path.write_text(text)
        return path

    def scene_file(self, text: str, name: str = "city.yaml") -> Path:
        self.n += 1
        folder = self.tmp / f"scene{self.n}"
        folder.mkdir()
        (folder / name).write_text(text)
        return folder / name

    def doctored_data(self, column: str, row: int, value) -> Path:
        """A copy of the tiny data set (and its scene) with one value changed, metadata kept."""
        self.n += 1
        folder = self.tmp / f"doctored{self.n}"
        folder.mkdir()
        shutil.copy(self.data_root / "data" / "scene.parquet", folder / "scene.parquet")
        table = pq.read_table(self.data_root / "data" / "pathloss.parquet")
        df = table.to_pandas()
        df.loc[row, column] = value
        out = pa.Table.from_pandas(df, schema=table.schema, preserve_index=False)
        pq.write_table(out.replace_schema_metadata(table.schema.metadata), folder / "pathloss.parquet")
        return folder / "pathloss.parquet"

    def policy_copy(self, out: Path | None = None) -> tuple[Path, Path]:
        """``(root, folder)``: a root holding a copy of the trained oracle-cep0 policy."""
        out = out or self.fresh()
        folder = out / "policy" / "oracle-cep0"
        shutil.copytree(self.policy_root / "policy" / "oracle-cep0", folder)
        return out, folder

    def toy_ckm(self, out: Path, name: str, kind: str, scene_ids: list[str]) -> Path:
        """An untrained CKM folder (a valid file set) that records ``scene_ids``."""
        import torch

        from ckmtool.ckm.model import Ckm, CkmArchitecture

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            ckm = Ckm(
                CkmArchitecture(width=8, n_blocks=1, scene_dim=4),
                kind=kind,
                label_mean_db=-90.0,
                scene_ids=scene_ids,
                scene_sizes_m=[(1000.0, 1000.0, 750.0)] * len(scene_ids),
            )
        ckm.save(out / "ckm" / name)
        return out / "ckm" / name
