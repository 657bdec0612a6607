# mk/avr.mk: the AVR firmware build (make firmware, make flash) and the simavr harness.
# The firmware for the ATmega328P. For now the portable core only: its objects and their sizes.
AVR_CFLAGS := -mmcu=atmega328p -DF_CPU=16000000L -Os -std=gnu11 -Wall -Wextra -ffunction-sections -fdata-sections
firmware: $(STAMP)
	@mkdir -p $(BUILD)/avr
	@for src in $(CORE_SRCS); do avr-gcc $(AVR_CFLAGS) -I$(CORE) -c $$src -o $(BUILD)/avr/$$(basename $${src%.c}).o || exit 1; done
	@echo "firmware: the Arduino application is not written yet (issues 3 and 4); portable core objects:"
	avr-size $(BUILD)/avr/*.o

