"""Operating a running system from outside: its simulated clock (pause, hold), its governors (policy switch,
hand-over) — for `fcp swap`, the benches and the live view's controls."""
