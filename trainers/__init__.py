"""Trainers (SAC for either seat) arrive with the trainers issue; nothing here yet."""
