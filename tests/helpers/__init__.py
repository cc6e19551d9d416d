"""Helpers the tests share.

Small synthetic stores, loader look-alikes written from the real loaders' rules, torchrun launching.
"""
