"""train — filled by a later issue."""
