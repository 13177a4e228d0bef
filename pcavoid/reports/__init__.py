"""Reports: terminal tables, the paper's figures, a report folder for a whole log, and the
sweep's and the study's output folders (matplotlib, HTML).

Only the modules that draw import matplotlib, and only the commands that draw import them:
``pcavoid info`` and ``pcavoid replay`` load the terminal tables alone.
"""
