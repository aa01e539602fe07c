"""Drone landing through trees in wind (the paper's Sec. VI-B): `drone_static` and `drone_dynamic` vision tasks.

A camera-driven CNN policy flies a constant-altitude drone to a landing pad; phi = trees and wind.
"""
