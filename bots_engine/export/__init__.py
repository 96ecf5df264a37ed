"""What a study produces for people and tools: CSV tables and the study plan, chart data for the dashboard,
and the result cache."""
