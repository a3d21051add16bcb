"""Synthetic culvert generator."""
