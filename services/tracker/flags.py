"""The tracker's command line beyond the shared node flags."""

from __future__ import annotations

import argparse

from nodekit.flags import node_parser, positive_number
from services.tracker.config import TrackerConfig
from services.tracker.cycle import MAX_FRAME_AGE, STALE_AFTER


def parser(service: str, description: str) -> argparse.ArgumentParser:
    """The node's parser: the shared flags, --config, and the control and staleness settings."""
    p = node_parser(service, description, TrackerConfig)
    p.add_argument("--rate", type=positive_number, default=50.0,
                   help="command rate [Hz] (default 50; the sim clock's steps: the bridge's control rate)")
    p.add_argument("--stale-after", type=positive_number, default=STALE_AFTER,
                   help=f"command a stop when the newest path is older than this [s] (default {STALE_AFTER:g}; "
                   "under the sim clock past the next frame's due time)")
    p.add_argument("--max-frame-age", type=positive_number, default=MAX_FRAME_AGE,
                   help="command a stop once the perception frame the newest path was planned from is older than "
                   f"this [s] (default {MAX_FRAME_AGE:g}; the hosts' clocks must agree to well within it)")
    return p
