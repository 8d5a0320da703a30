"""The tools around training, apart from the actors: suites of runs and their runner (``valex
experiment``), expert demonstrations for GAIL (``valex record-expert``) and ONNX export (``valex
export-onnx``). ``valex report`` is :mod:`valex.report`."""
