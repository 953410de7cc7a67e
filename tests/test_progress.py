"""The stage bar of long studies (`hvfc experiment all`): each stage named as it starts,
counted once it is done."""

import io

from hvfc_viewer.study.progress import StageBar


def test_each_stage_is_named_then_counted():
    out = io.StringIO()
    bar = StageBar(["Case 1", "Case 2", "the report"], "hvfc experiment all", stream=out)
    for _ in range(3):
        bar.next()
    bar.close()
    states = [s.strip() for s in out.getvalue().split("\r") if s.strip()]
    named = [s for s in states if "running" in s]
    assert [s.split("running ")[1] for s in named] == ["Case 1", "Case 2", "the report"]
    assert [s.split(": ")[1].split(" stages")[0] for s in named] == ["0/3", "1/3", "2/3"]
    assert states[-1].startswith("hvfc experiment all: 3/3 stages") and states[-1].endswith("done")
