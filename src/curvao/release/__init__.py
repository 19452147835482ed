"""Runs kept in the repository part by part, their published stores and replays."""
