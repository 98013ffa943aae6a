"""Studies: experiments declared as specs (trials, selection on validation, a sealed test split, a report),
run serially or on Ray, with a results store and a ledger of test reads (``ldvrl-bench study``)."""

from pathlib import Path

#: The specs shipped with the package (``ldvrl-bench study list``); ``study run NAME`` finds them here.
SPECS_DIR = Path(__file__).parent / "specs"
