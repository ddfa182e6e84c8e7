"""sim_bridge_pkg."""
