"""The BOTS study designer dashboard (``streamlit run app/main.py``): pages, charts and session state.

All computation comes from ``bots_engine``; this package only draws widgets and figures.
"""
