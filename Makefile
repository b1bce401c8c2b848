# sushi-prt: the README's two commands are `make demo` and `make test`.
.PHONY: setup demo test test-all bench lint validate-gltf clean

setup:
	bash scripts/setup.sh

# Bake and relight the bundled default scene into build/hall (preview: build/hall/relit/preview.png).
demo: setup
	.venv/bin/sushi-prt demo --out build/hall

# The default test suite (slow-marked tests excluded; run them with `make test-all`).
test: setup
	.venv/bin/python -m pytest -q

test-all: setup
	.venv/bin/python -m pytest -q -m ""

bench: setup
	.venv/bin/python benchmarks/bake_throughput.py

# The Khronos glTF-Validator's report on the default scene's runtime scene (run `make demo` first).
validate-gltf: setup
	node tools/gltf/validate.mjs build/hall/export/scene.glb

lint:
	.venv/bin/python -m ruff check sushi_prt mitsuba_plugins tests benchmarks scripts

clean:
	rm -rf build .venv
