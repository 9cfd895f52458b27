"""Figures, tables and written reports."""
