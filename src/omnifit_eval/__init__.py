"""OmniFit evaluation: metrics, benchmark splits, leaderboard and reports."""
