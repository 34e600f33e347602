"""Gait design: Bezier virtual constraints, 2-step periodic optimization, the gait library."""
