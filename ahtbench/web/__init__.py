"""`ahtbench serve`: a browser game in which a person plays one seat and an agent the other.

Modules, one concept each:

* `game`: one game on the real engine, the tick rule and what every step records;
* `players`: the agents a study offers (files and checkpoints in the evaluator's sandbox, or
  built-in references in-process) and the seat that asks them for an action once per tick;
* `records`: the games' tables in the results store, stored runs, replay and export;
* `study`: the counterbalanced order of agents and layouts a participant plays;
* `page`: the HTML page and its canvas drawing code (no asset is fetched from anywhere);
* `app`: the ASGI app (Starlette) and the websocket game loop;
* `loadtest`: simulated websocket clients, for the load test and its figures.

The extra ``web`` installs what this needs: ``pip install -e '.[web]'``.
"""
