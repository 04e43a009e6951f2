"""granbeam analysis: theory (Melnikov), sweeps, spectra and replay of recorded runs."""
