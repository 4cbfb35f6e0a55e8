"""The container-ship experiment of the paper: constants and problems (``problem``), the batch solve
and its table (``batch``), ``torchplan paper`` (``paper``), figures (``plotting``) and the CasADi baseline
(``baseline``)."""
