"""Zenoh transport layer: sessions from config, key expressions, codecs, QoS, service runner.

Algorithms never import this package; services are thin loops that use it at the edges.
"""
