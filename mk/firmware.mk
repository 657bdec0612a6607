# mk/firmware.mk: the portable firmware core on the PC: the simulator library (plain and ASan/UBSan), seagr-fwsim, warning checks.
FWSIM_DIR := firmware/arduino/sim
FWSIM_SRCS := $(FWSIM_DIR)/sim_hal.c $(FWSIM_DIR)/sim_model.c   # the simulated board (sim_model: shared with seagr-simavr)
FWSIM_HDRS := $(wildcard $(FWSIM_DIR)/*.h)

.PHONY: firmware-warnings bench-firmware

$(NATIVE)/libseagr_sim.so: $(CORE_SRCS) $(FWSIM_SRCS) $(CORE_HDRS) $(FWSIM_HDRS)
	@mkdir -p $(@D)
	$(CC) $(NATIVE_CFLAGS) -I$(FWSIM_DIR) -fPIC -shared $(CORE_SRCS) $(FWSIM_SRCS) -o $@

$(NATIVE)/libseagr_sim_asan.so: $(CORE_SRCS) $(FWSIM_SRCS) $(CORE_HDRS) $(FWSIM_HDRS)
	@mkdir -p $(@D)
	$(CC) $(NATIVE_CFLAGS) $(ASAN_FLAGS) -I$(FWSIM_DIR) -fPIC -shared $(CORE_SRCS) $(FWSIM_SRCS) -o $@

# The simulator process contract (options, commands, scenario, pty, trace, stats): one module, also in seagr-simavr.
SIM_CONTRACT_SRCS := $(FWSIM_DIR)/sim_contract.c
$(NATIVE)/seagr-fwsim: $(CORE_SRCS) $(FWSIM_SRCS) $(SIM_CONTRACT_SRCS) $(FWSIM_DIR)/fwsim_main.c $(CORE_HDRS) $(FWSIM_HDRS)
	@mkdir -p $(@D)
	$(CC) $(NATIVE_CFLAGS) -Wno-conversion -I$(FWSIM_DIR) $(CORE_SRCS) $(FWSIM_SRCS) $(SIM_CONTRACT_SRCS) $(FWSIM_DIR)/fwsim_main.c -o $@ -lutil -lm

# The core must compile warning-free for the PC (gcc) and for the Uno (avr-gcc); the stamp records that it did.
$(NATIVE)/firmware-warnings.stamp: $(CORE_SRCS) $(CORE_HDRS)
	@mkdir -p $(@D)/fw-warn
	@for src in $(CORE_SRCS); do \
	  $(CC) -std=c11 -O2 -Wall -Wextra -Wconversion -Werror -I$(CORE) -c $$src -o $(@D)/fw-warn/$$(basename $${src%.c}).o || exit 1; \
	  avr-gcc -mmcu=atmega328p -DF_CPU=16000000L -Os -std=gnu11 -Wall -Wextra -Wconversion -Werror -I$(CORE) -c $$src -o $(@D)/fw-warn/$$(basename $${src%.c}).avr.o || exit 1; \
	done
	@! grep -nE '#include *[<"](Arduino|WProgram)|\<(delay|delayMicroseconds|pulseIn|malloc|calloc|realloc|free)\s*\(' $(CORE_SRCS) $(CORE_HDRS) \
	  || { echo "firmware core: Arduino include, blocking call or heap use (above)"; exit 1; }
	@touch $@
	@echo "firmware core: warning-free with gcc and avr-gcc, no Arduino include, delay, pulseIn or heap"

firmware-warnings: $(NATIVE)/firmware-warnings.stamp

bench-firmware: $(NATIVE)/libseagr_sim.so
	$(PY) tools/bench_firmware.py

TEST_PREREQS += $(NATIVE)/firmware-warnings.stamp $(NATIVE)/libseagr_sim.so $(NATIVE)/libseagr_sim_asan.so $(NATIVE)/seagr-fwsim
SIMS += $(NATIVE)/seagr-fwsim
BENCHES += bench-firmware
