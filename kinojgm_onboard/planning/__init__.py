"""Planning: Kino-JSS (global), the Kino-RS baseline, the local planner and safe corridors."""
