"""The data folder's SQLite store and the conversions between its records and the wire.

:mod:`.store` (demonstrations, samples, skills with versions, learn reports), :mod:`.samples`
(one tracker sample as a row of floats), :mod:`.provenance` (where a copied skill came from),
:mod:`.records` (every stored record as a wire message and back).
"""
