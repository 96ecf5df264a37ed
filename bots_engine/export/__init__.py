"""What a study produces for people and tools: CSV tables and the study plan, chart data for the dashboard,
every plotly figure and the HTML reports - presentation only (the result cache, which computes, is
``bots_engine.simulation.cache``)."""
