"""What a live decision swap did, in the lines `fcp swap` prints (and the viewer's `swap_policy` / `hand_over`
answer): one line per governor for a policy switch, one line for a hand-over. The result is remote/swap.py's."""

from __future__ import annotations

from typing import Any


def swap_lines(result: dict[str, Any]) -> list[str]:
    """The lines of `switch_policy`'s or `replace_governor`'s result (its "replace" tells which)."""
    if result["replace"]:
        old, new = result["old"], result["new"]
        before = "none" if old is None else f"{old['instance']} ({old['policy']})"
        after = f"{new['instance']} ({new['policy']}, epoch {new['epoch']})"
        return [f"decision: {before} → {after}; old governor: {result['old_stopped'] or 'none'}"]
    return [f"decision {s['instance']} ({s['role']}, epoch {s['epoch']}): {s['old']} → {s['new']}"
            for s in result["instances"]]
