"""Jobs: one Hydra job (run, link level) from config to record, sweeps, resumable episodes,
progress."""
