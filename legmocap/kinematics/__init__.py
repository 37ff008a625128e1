"""Segment frames from landmarks, joint angles (ISB / Grood & Suntay) and filtering."""
