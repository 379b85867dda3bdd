"""Tests of gpfl_drake.mismatch.report's issue-#16 tables and figures, on hand-made records whose ratios are known."""

import pytest

from gpfl_drake.mismatch.report import target_table, write_target_report
from helpers import assert_png


def _runs(errors_by_omega, failed=()):
    return {"no_error": {w: {str(s): {"error_deg": e, "joint": 1, "failed": (w, s) in failed} for s, e in enumerate(errors)}
                         for w, errors in errors_by_omega.items()}}


RECORD = {"settings": {"seeds": [0, 1]}, "rows": {"default": {
    "nominal FL": _runs({"10.0": [4.0, 20.0], "25.0": [1.0, 2.0]}, failed={("10.0", 1)}),
    "oracle FL": _runs({"10.0": [0.2, 0.3], "25.0": [0.2, 0.3]}),
    "GP-FL-DCE (GIP residual)": _runs({"10.0": [3.0, 8.0], "25.0": [0.4, 1.2]}),
}}}


def test_target_table_takes_the_worst_seed_and_flags_the_half():
    lines = target_table(RECORD).splitlines()
    # ω = 10: worst 8 against worst 20 → 0.40, met; per seed 3/4 = 0.75; nominal failed once
    assert lines[2] == "| default | no error | 10 | 20 | 8 | 0.40 | **yes** | 0.75 | 1 / 0 | 0.3 |"
    # ω = 25: worst 1.2 against 2 → 0.60, missed; per seed max(0.4, 0.6)
    assert lines[3] == "| default | no error | 25 | 2 | 1.2 | 0.60 | no | 0.60 | 0 / 0 | 0.3 |"


def test_target_report_writes_its_figure(tmp_path):
    printed = write_target_report(RECORD, tmp_path)
    assert printed.startswith("Targets (worst over seeds 0, 1)") and assert_png(tmp_path / "mismatch_targets.png") is None
    with pytest.raises(ValueError, match="one learned controller beside nominal and oracle FL, this one \\[\\]"):
        target_table({"rows": {"default": {"nominal FL": {}, "oracle FL": {}}}})
