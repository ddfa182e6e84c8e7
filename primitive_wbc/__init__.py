"""primitive_wbc."""
