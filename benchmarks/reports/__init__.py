"""What the results say: markdown tables, figures, statistics, and the claims with their verdict rules."""
