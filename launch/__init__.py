"""Launching the distributed system: one run's processes (the supervisor, by run id) and the distributed run of
`fcp run` / `fcp demo` / `fcp up`."""
