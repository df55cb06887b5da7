"""Plots of motion and interaction entities (needs matplotlib: `pip install -e ".[viz]"`)."""
