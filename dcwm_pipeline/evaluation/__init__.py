"""Evaluation: seeded episodes, success/return metrics with bootstrap intervals, mp4 videos, PNG plots."""
