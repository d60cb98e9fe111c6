"""Files in and out: MCAP export and import, execution recordings, CSV demonstrations, plots.

Nothing here imports the Zenoh node: :mod:`.mcap_writer`, :mod:`.mcap_export`,
:mod:`.mcap_import`, :mod:`.recordings` (the folder of execution recordings), :mod:`.demo_csv`
(a folder of CSV demonstrations), :mod:`.plots` (figures like the paper's).
"""
