"""What a user reads: result records, ranked tables, figures."""
