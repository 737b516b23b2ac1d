"""A real city's SUMO network imported (``mixflow import-sumo``, in progress): its expressway's direction chains
and ramps (:mod:`mixflow.city.expressway`) and its streets in connected regions (:mod:`mixflow.city.partition`),
read by :mod:`mixflow.city.network`. Needs the optional extra ``city`` (sumolib, pymetis)."""
