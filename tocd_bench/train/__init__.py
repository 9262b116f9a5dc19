"""``tocd-bench train``: the trainer and the checkpoint format."""
