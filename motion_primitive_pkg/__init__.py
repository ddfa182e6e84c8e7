"""motion_primitive_pkg."""
