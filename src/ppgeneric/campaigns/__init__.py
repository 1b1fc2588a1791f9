"""Campaigns: many runs of one scenario family (study files and sweep files)."""
