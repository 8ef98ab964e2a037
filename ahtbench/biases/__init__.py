"""The old home of `ahtbench.partners.biases`, kept because every stored partner spec of the chef
family names its factory ``ahtbench.biases:chef`` (the specs' content is the partner set's
fingerprint, so renaming it would make every stored result another partner set)."""

from ahtbench.partners.biases import (  # noqa: F401
    Delayed,
    Noisy,
    Slowed,
    chef,
    delayed,
    myopic,
    noisy,
    preferring,
    slowed,
)
