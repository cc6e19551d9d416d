"""Kept for scripts of feltcli 0.2 (goes away in 0.3): ``felt augment`` on torchrun ranks is now the
same phases as one process, stated in order by :mod:`feltcli.augment.run`; the row ranges are
:class:`feltcli.augment.rows.RangeRows`."""

from __future__ import annotations

from feltcli.augment.rows import check_multi_writer, plan_key_ranges

__all__ = ["check_multi_writer", "plan_key_ranges"]
