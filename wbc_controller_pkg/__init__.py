"""wbc_controller_pkg."""
