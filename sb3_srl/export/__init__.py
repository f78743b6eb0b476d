"""
Deploying the actor alone: the trained SRL actor as an ONNX or TorchScript graph, and a runner for it.
Imports neither onnx nor onnxruntime until they are used (``pip install 'sb3-srl[export]'``).
"""

from sb3_srl.export.exporter import FORMATS, export_actor
from sb3_srl.export.graphs import FirstStepGraph, NextStepGraph, SequenceGraph
from sb3_srl.export.runner import OnnxSequenceActor

__all__ = ["FORMATS", "FirstStepGraph", "NextStepGraph", "OnnxSequenceActor", "SequenceGraph", "export_actor"]
