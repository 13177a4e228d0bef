"""Fuzzing, and the independent implementation on real logs."""
