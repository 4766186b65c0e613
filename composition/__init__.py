"""The in-process composition of the stages: the pipeline of the four FCP cores, their configs in one model, and
the closed loop that plugs it into the drive loop (`simulation.drive`) — `fcp plan`, `fcp sim`, replay, benches."""
