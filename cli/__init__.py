"""Command-line front ends of planemesh (and, later, gsplane_train)."""
