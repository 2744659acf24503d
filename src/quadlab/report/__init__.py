"""Presentation: plain-text tables (``tables``), static figures (``figures``) and, with the
``lab`` extra, self-contained HTML reports (``html``). Nothing here runs a simulation.
"""
