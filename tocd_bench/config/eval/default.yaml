# The world's own protocol: every fixed route of its test towns, all weathers, 3 repetitions
# (tocd-bench protocol lists them). eval=paper drives the paper's sections instead.
