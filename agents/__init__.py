"""Agents (SOS tracker, RMP baseline, SB3 training): see the open issues; none shipped yet."""
