# mk/avr.mk: the AVR firmware (make firmware, make flash) and the simavr harness (build/avr/seagr-simavr).
# Builds firmware/arduino (src/ + lib/seagr/) for the ATmega328P with Debian's avr-gcc and the
# arduino-core-avr core; see /work/shared/notes/avr-and-simavr.md for why each flag is there.
AVR := $(BUILD)/avr
ARDUINO_AVR := /usr/share/arduino/hardware/arduino/avr
ARDUINO_CORE_DIR := $(ARDUINO_AVR)/cores/arduino
ARDUINO_VARIANT_DIR := $(ARDUINO_AVR)/variants/standard
AVR_FLASH_MAX := 16384
AVR_RAM_MAX := 1024
PORT ?= /dev/ttyACM0

AVR_DEFS := -mmcu=atmega328p -DF_CPU=16000000L -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR
AVR_COMMON := $(AVR_DEFS) -Os -g -ffunction-sections -fdata-sections -flto -fno-fat-lto-objects
AVR_INC := -I$(ARDUINO_CORE_DIR) -I$(ARDUINO_VARIANT_DIR)
AVR_C := avr-gcc $(AVR_COMMON) -std=gnu11
AVR_CXX := avr-g++ $(AVR_COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -DDECIMAL_DIG=__DECIMAL_DIG__
AVR_WARN := -Wall -Wextra -Werror

# The Arduino core (third-party code: built without our warning flags), archived for LTO.
ARDUINO_CORE_SRCS := $(wildcard $(ARDUINO_CORE_DIR)/*.c $(ARDUINO_CORE_DIR)/*.cpp $(ARDUINO_CORE_DIR)/*.S)
ARDUINO_CORE_OBJS := $(patsubst $(ARDUINO_CORE_DIR)/%,$(AVR)/arduino-core/%.o,$(ARDUINO_CORE_SRCS))
FW_SRC := firmware/arduino/src
FW_SRCS := $(wildcard $(FW_SRC)/*.c $(FW_SRC)/*.cpp)
FW_HDRS := $(wildcard $(FW_SRC)/*.h) $(CORE_HDRS)
FW_OBJS := $(patsubst $(FW_SRC)/%,$(AVR)/src/%.o,$(FW_SRCS)) $(patsubst $(CORE)/%,$(AVR)/lib/%.o,$(CORE_SRCS))

.PHONY: firmware flash

firmware: $(AVR)/seagr.hex
	@avr-size -C --mcu=atmega328p $(AVR)/seagr.elf
	@set -- $$(avr-size -A $(AVR)/seagr.elf | awk '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} END{print t+d, d+b}'); \
	 echo "firmware: flash $$1 B (limit $(AVR_FLASH_MAX)), static RAM $$2 B (limit $(AVR_RAM_MAX))"; \
	 if [ $$1 -gt $(AVR_FLASH_MAX) ]; then echo "firmware: FLASH BUDGET EXCEEDED" >&2; exit 1; fi; \
	 if [ $$2 -gt $(AVR_RAM_MAX) ]; then echo "firmware: STATIC RAM BUDGET EXCEEDED" >&2; exit 1; fi

$(AVR)/arduino-core/%.c.o: $(ARDUINO_CORE_DIR)/%.c
	@mkdir -p $(@D)
	$(AVR_C) $(AVR_INC) -c $< -o $@
$(AVR)/arduino-core/%.cpp.o: $(ARDUINO_CORE_DIR)/%.cpp
	@mkdir -p $(@D)
	$(AVR_CXX) $(AVR_INC) -c $< -o $@
$(AVR)/arduino-core/%.S.o: $(ARDUINO_CORE_DIR)/%.S
	@mkdir -p $(@D)
	avr-gcc $(AVR_DEFS) -x assembler-with-cpp $(AVR_INC) -c $< -o $@
$(AVR)/arduino-core.a: $(ARDUINO_CORE_OBJS)
	rm -f $@
	avr-gcc-ar rcs $@ $^

$(AVR)/src/%.c.o: $(FW_SRC)/%.c $(FW_HDRS)
	@mkdir -p $(@D)
	$(AVR_C) $(AVR_WARN) $(AVR_INC) -I$(CORE) -c $< -o $@
$(AVR)/src/%.cpp.o: $(FW_SRC)/%.cpp $(FW_HDRS)
	@mkdir -p $(@D)
	$(AVR_CXX) $(AVR_WARN) $(AVR_INC) -I$(CORE) -c $< -o $@
$(AVR)/lib/%.c.o: $(CORE)/%.c $(CORE_HDRS)
	@mkdir -p $(@D)
	$(AVR_C) $(AVR_WARN) -I$(CORE) -c $< -o $@

$(AVR)/seagr.elf: $(FW_OBJS) $(AVR)/arduino-core.a
	avr-gcc -mmcu=atmega328p -Os -flto -fuse-linker-plugin -Wl,--gc-sections -o $@ $(FW_OBJS) $(AVR)/arduino-core.a -lm
$(AVR)/seagr.hex: $(AVR)/seagr.elf
	avr-objcopy -O ihex -R .eeprom $< $@

flash: firmware
	avrdude -p atmega328p -c arduino -P $(PORT) -b 115200 -D -U flash:w:$(AVR)/seagr.hex:i

# The simavr harness: the real ELF on a simulated ATmega328P with HC-SR04, servo recorder and a pty.
# It links the simulator contract and world model that seagr-fwsim links (firmware/arduino/sim, mk/firmware.mk).
SIM_DIR := firmware/arduino/sim
SIMAVR_CFLAGS := -std=gnu11 -O2 -g -Wall -Wextra -Werror -I$(SIM_DIR) -I$(CORE) -idirafter /usr/include/simavr -idirafter /usr/include/simavr/parts
SIMAVR_SRCS := tools/simavr/seagr_simavr.c $(SIM_DIR)/sim_contract.c $(SIM_DIR)/sim_model.c
$(AVR)/seagr-simavr: $(SIMAVR_SRCS) $(SIM_DIR)/sim_contract.h $(SIM_DIR)/sim_model.h $(CORE)/seagr_protocol.h
	@mkdir -p $(@D)
	$(CC) $(SIMAVR_CFLAGS) $(SIMAVR_SRCS) -o $@ $$(pkg-config --libs simavr simavrparts) -lelf -lutil -lm

# Test ELFs that check the harness itself (tests/test_hil_harness.py): the e-stop pin, the TIFR1 fix.
AVR_TEST_ELFS := $(AVR)/test_estop.elf $(AVR)/test_tifr1.elf
$(AVR)/test_%.elf: tests/c/avr_%.c
	@mkdir -p $(@D)
	avr-gcc -mmcu=atmega328p -DF_CPU=16000000L -Os -std=gnu11 $(AVR_WARN) $< -o $@

TEST_PREREQS += firmware $(AVR)/seagr-simavr $(AVR_TEST_ELFS)
SIMS += $(AVR)/seagr-simavr $(AVR)/seagr.elf  # the harness and the firmware it loads

# Size, free stack, loop time, step-back, fallback and GREET->ACK of the real binary (DESIGN section 5).
.PHONY: bench-firmware-avr
bench-firmware-avr: $(STAMP) firmware $(AVR)/seagr-simavr
	$(PY) tools/bench_firmware_avr.py
BENCHES += bench-firmware-avr

# PlatformIO's build of the same sources (platformio.ini) must give the sizes make firmware gives: through
# ../shared/pio-offline (PlatformIO without its registry, with Debian's avr-gcc) when that kit exists,
# else plain pio; skipped with a message when neither is there.
PIO_OFFLINE := ../shared/pio-offline/pio-offline
# flash (.text + .data) and static RAM (.data + .bss) of an ELF, as make firmware prints them
AVR_SIZES = avr-size -A $(1) | awk '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} END{print t+d, d+b}'
.PHONY: pio-check
pio-check: firmware
	@if [ -x $(PIO_OFFLINE) ]; then pio=$(PIO_OFFLINE); elif command -v pio >/dev/null; then pio=pio; \
	 else echo "pio-check: skipped: neither $(PIO_OFFLINE) nor pio is available"; exit 0; fi; \
	 echo "pio-check: $$pio run -e uno"; $$pio run -e uno || exit 1; \
	 echo "pio-check: $$pio test -e native"; $$pio test -e native || exit 1; \
	 set -- $$($(call AVR_SIZES,.pio/build/uno/firmware.elf)) $$($(call AVR_SIZES,$(AVR)/seagr.elf)); \
	 echo "pio-check: PlatformIO flash $$1 B, static RAM $$2 B; make firmware flash $$3 B, static RAM $$4 B"; \
	 if [ "$$1" != "$$3" ] || [ "$$2" != "$$4" ]; then echo "pio-check: PlatformIO's build differs from make firmware's" >&2; exit 1; fi
