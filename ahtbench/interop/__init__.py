"""Agents from other stacks as ordinary submissions, and ours for theirs.

* `jaxmarl`: JaxMARL's IPPO-FF params -> an ahtbench policy checkpoint (`ahtbench import jaxmarl`);
* `params_files`: the params file formats it reads (flax msgpack, ``.npz``, pickle), without jax;
* `onnx_agent`: an ONNX model played as an `Agent` (``ahtbench evaluate policy.onnx``);
* `onnx_export`: an ahtbench checkpoint written as ONNX (`ahtbench export onnx`).
"""
