"""Expert datasets: collection (``tocd-bench collect``) and the validated shard reader."""
