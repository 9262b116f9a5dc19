"""Built-in tocd-bench plugins, installed as the package ``tocd_bench_plugins``."""
