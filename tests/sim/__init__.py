"""Tests of the closed-loop simulator (pcavoid.sim) and its worlds."""
