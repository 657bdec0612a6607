# Makefile: the entry points of SEAGR: setup, generate, firmware, sim, test, demo and bench.
# A fresh machine needs only `make demo` and `make test`; both run `setup` (idempotent) first.
SHELL := /bin/bash
.DEFAULT_GOAL := help
PY := .venv/bin/python
STAMP := .venv/.setup-done
BUILD := build
NATIVE := $(BUILD)/native
CORE := firmware/arduino/lib/seagr
CC ?= gcc
NATIVE_CFLAGS := -std=c11 -O2 -g -Wall -Wextra -Wconversion -Werror -I$(CORE)
ASAN_FLAGS := -O1 -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
CORE_SRCS := $(wildcard $(CORE)/*.c)   # every core source builds for both gcc and avr-gcc
CORE_HDRS := $(wildcard $(CORE)/*.h)

.PHONY: help setup generate check-generated native test demo firmware sim bench clean

# Set-up installs the toolchains whose files the rules below list (the Arduino core's sources are a
# wildcard), so every goal but help, setup and clean runs set-up first, through an included stamp
# makefile, and make then reads its rules again with the toolchains in place.
ifneq ($(filter-out help setup clean,$(MAKECMDGOALS)),)
include $(BUILD)/setup.mk
endif
$(BUILD)/setup.mk: $(STAMP)
	@mkdir -p $(@D)
	@echo "# made after set-up: its only purpose is to make make read the rules again" > $@

# Each area adds its own targets in mk/*.mk and appends to these lists.
TEST_PREREQS := native $(BUILD)/avr/bench_codec.elf   # built before the Python tests run
C_TESTS :=               # commands run by make test before pytest
BENCHES :=               # targets run by make bench
SIMS :=                  # targets built by make sim
-include mk/*.mk

help:
	@echo "make demo    - run SEAGR on its built-in default (firmware simulator, sample scene)"
	@echo "make test    - install what is needed, check generated code, run every test"
	@echo "make setup | generate | check-generated | firmware | pio-check | sim | bench | clean"

setup: $(STAMP)
$(STAMP): tools/setup.sh requirements.lock pyproject.toml
	tools/setup.sh
	touch $@

generate: $(STAMP)
	$(PY) tools/gen_protocol.py
	$(PY) tools/gen_vectors.py
	$(PY) tools/gen_settings.py

check-generated: $(STAMP)
	$(PY) tools/gen_protocol.py --check
	$(PY) tools/gen_vectors.py --check
	$(PY) tools/gen_settings.py --check

# Native (PC) builds of the portable core for the tests: plain and sanitized.
native: $(NATIVE)/libcodec.so $(NATIVE)/libcodec_asan.so $(NATIVE)/test_vectors

$(NATIVE)/libcodec.so: $(CORE)/seagr_frame.c tests/c/codec_shim.c $(CORE_HDRS)
	@mkdir -p $(@D)
	$(CC) $(NATIVE_CFLAGS) -fPIC -shared $(filter %.c,$^) -o $@

$(NATIVE)/libcodec_asan.so: $(CORE)/seagr_frame.c tests/c/codec_shim.c $(CORE_HDRS)
	@mkdir -p $(@D)
	$(CC) $(NATIVE_CFLAGS) $(ASAN_FLAGS) -fPIC -shared $(filter %.c,$^) -o $@

$(NATIVE)/test_vectors: tests/c/test_vectors.c $(CORE)/seagr_frame.c $(CORE_HDRS)
	@mkdir -p $(@D)
	$(CC) $(NATIVE_CFLAGS) $(ASAN_FLAGS) $(filter %.c,$^) -o $@

test: $(STAMP) check-generated $(TEST_PREREQS)
	$(NATIVE)/test_vectors protocol/vectors/frames.txt
	@for t in $(C_TESTS); do echo "$$t"; $$t || exit 1; done
	$(PY) -m pytest

demo: $(STAMP) native
	.venv/bin/seagr-host demo

sim: $(SIMS)
	@echo "sim: built $(strip $(SIMS)) (seagr-host sim --firmware native|avr runs one behind a pty)"

bench: $(STAMP) native bench-codec $(BENCHES)

# The codec on the ATmega328P itself: cycle counts from Timer1, run on simavr (16 MHz: 16 cycles = 1 us).
$(BUILD)/avr/bench_codec.elf: tests/c/avr_bench_codec.c $(CORE)/seagr_frame.c $(CORE_HDRS)
	@mkdir -p $(@D)
	avr-gcc -mmcu=atmega328p -DF_CPU=16000000L -Os -std=gnu11 -Wall -Wextra -Werror -I$(CORE) $(filter %.c,$^) -o $@

.PHONY: bench-codec
bench-codec: $(BUILD)/avr/bench_codec.elf
	$(CC) -std=c11 -O2 -I$(CORE) tests/c/bench_codec.c $(CORE)/seagr_frame.c -o $(NATIVE)/bench_codec
	$(NATIVE)/bench_codec
	simavr -m atmega328p -f 16000000 $< 2>&1 | grep -a 'AVR codec' | sed 's/\x1b\[[0-9;]*m//g'
	$(PY) tools/bench_codec.py

clean:
	rm -rf $(BUILD)
