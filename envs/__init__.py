"""Gymnasium environments on PyBullet (L-turn, forest, indoor A1): see the open issues; nothing
is registered yet."""
