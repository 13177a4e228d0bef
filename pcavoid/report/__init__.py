"""Reporters: the paper's figures, and a report folder for a whole log (matplotlib, HTML).

Imported only by the commands that draw; ``pcavoid info`` and ``pcavoid replay`` never load
matplotlib.
"""
