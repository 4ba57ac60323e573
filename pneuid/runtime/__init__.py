"""Run-time machinery shared by :mod:`pneuid.identify` and :mod:`pneuid.sim`, below both.

:mod:`pneuid.runtime.compile` compiles CasADi Functions to native code and caches them on disk.
"""
