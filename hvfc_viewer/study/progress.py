"""Progress of a long study on stderr: a tqdm bar over its named stages, the one running
named beside it (`hvfc experiment all` runs for minutes: it says where it is)."""

from __future__ import annotations

import sys

from tqdm import tqdm


class StageBar:
    """`next()` before each stage: the previous one counts as done and the bar names the
    next; `close()` after the last."""

    def __init__(self, names, what: str = "hvfc experiment", stream=None,
                 disable: bool = False) -> None:
        self.names = list(names)
        self.index = -1
        self.bar = tqdm(total=len(self.names), desc=what, unit="stage",
                        file=stream or sys.stderr, disable=disable, mininterval=0.0,
                        bar_format="{desc}: {n}/{total} stages |{bar:20}| {elapsed}{postfix}")

    def next(self) -> None:
        self.index += 1
        if self.index < len(self.names):
            self.bar.set_postfix_str(f"running {self.names[self.index]}", refresh=False)
        if self.index > 0:
            self.bar.update(1)
        else:
            self.bar.refresh()

    def close(self) -> None:
        self.bar.set_postfix_str("done", refresh=False)
        self.bar.update(len(self.names) - self.bar.n)
        self.bar.close()
