"""Flax networks and learned models (policies, values, dynamics). Filled by later issues."""
