"""Human play as data: the Carroll et al. (2019) games (`data`: fetch, verify, convert, load),
their replay check through the engine (`replay`), and people's games from `ahtbench serve`
studies written out in the same formats (`export`)."""
