"""The node framework: what every service node shares (its flags, inputs, threads and serve loop), below the
stages and above the transport (`common.transport`)."""
