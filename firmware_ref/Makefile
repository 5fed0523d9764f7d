# firmware_ref: build and test the C reference on the host.
#   make                      policy + board test programs for BUNDLE (default: the shipped Floating Platform)
#   make BUNDLE=../models/intball2/bundle BUILD=build/intball2
#   make sanitize             the same with AddressSanitizer + UBSan (into $(BUILD)-san)
#   make bench                hgnc_act / hgnc_set_embedding timing at -O2 and RAM/flash from `size`
#   make mcu                  the same programs cross-compiled for each MCU_TARGETS (default Cortex-M4F, Cortex-M7;
#                             also m0p, m3: Cortex-M0+ / M3 without FPU) into $(BUILD)/<target>/*.elf, with
#                             mcu/startup.c and mcu/mps2.ld (QEMU's MPS2 boards)
#   make mcu-bench            instructions, flash, RAM and stack per target: ../benchmarks/firmware_mcu.py
CC ?= cc
PYTHON ?= ../.venv/bin/python
BUNDLE ?= ../models/floating_platform/bundle
BUILD ?= build/default
OPT ?= -O2
WARN := -std=c99 -Wall -Wextra -Werror -pedantic -Wdouble-promotion
CFLAGS_ALL = $(WARN) $(OPT) $(EXTRA_CFLAGS) -I. -I$(BUNDLE)
SAN := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1

.PHONY: all sanitize bench mcu mcu-bench clean

all: $(BUILD)/policy_test $(BUILD)/board_test

$(BUILD):
	mkdir -p $@

$(BUILD)/hgnc_policy.o: hgnc_policy.c hgnc_policy.h $(BUNDLE)/policy.h | $(BUILD)
	$(CC) $(CFLAGS_ALL) -c hgnc_policy.c -o $@

$(BUILD)/thruster_board.o: thruster_board.c thruster_board.h | $(BUILD)
	$(CC) $(CFLAGS_ALL) -c thruster_board.c -o $@

$(BUILD)/policy_test: test/policy_test.c $(BUILD)/hgnc_policy.o
	$(CC) $(CFLAGS_ALL) test/policy_test.c $(BUILD)/hgnc_policy.o -o $@ -lm

$(BUILD)/board_test: test/board_test.c $(BUILD)/thruster_board.o
	$(CC) $(CFLAGS_ALL) test/board_test.c $(BUILD)/thruster_board.o -o $@

$(BUILD)/bench: test/bench.c $(BUILD)/hgnc_policy.o
	$(CC) $(CFLAGS_ALL) test/bench.c $(BUILD)/hgnc_policy.o -o $@ -lm

sanitize:
	$(MAKE) all BUILD=$(BUILD)-san OPT="$(SAN)"

bench: $(BUILD)/bench $(BUILD)/thruster_board.o
	@$(BUILD)/bench
	@size $(BUILD)/hgnc_policy.o $(BUILD)/thruster_board.o

# ---- Cortex-M (arm-none-eabi-gcc + newlib; run under qemu-system-arm with semihosting) ----
ARM_CC ?= arm-none-eabi-gcc
MCU_TARGETS ?= m4f m7
MCU_CPU_m4f := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
MCU_CPU_m7 := -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv5-d16
# No FPU: every float operation is a libgcc soft-float call (the int8 bundles' integer path is for these)
MCU_CPU_m0p := -mcpu=cortex-m0plus -mthumb -mfloat-abi=soft
MCU_CPU_m3 := -mcpu=cortex-m3 -mthumb -mfloat-abi=soft
MCU_OPT ?= -O2
MCU_CFLAGS = $(WARN) $(MCU_OPT) -ffunction-sections -fdata-sections $(EXTRA_CFLAGS) -I. -Imcu -I$(BUNDLE)
MCU_LD := -T mcu/mps2.ld -nostartfiles -Wl,--gc-sections

# $(1): target name. Test drivers talk over semihosting stdin/stdout (newlib's rdimon); the benchmark image links
# no stdio at all, so its size is the policy's (plus a 100-byte startup and driver).
define mcu_target
$(BUILD)/$(1):
	mkdir -p $$@
$(BUILD)/$(1)/hgnc_policy.o: hgnc_policy.c hgnc_policy.h $(BUNDLE)/policy.h | $(BUILD)/$(1)
	$(ARM_CC) $(MCU_CPU_$(1)) $(MCU_CFLAGS) -c hgnc_policy.c -o $$@
$(BUILD)/$(1)/thruster_board.o: thruster_board.c thruster_board.h | $(BUILD)/$(1)
	$(ARM_CC) $(MCU_CPU_$(1)) $(MCU_CFLAGS) -c thruster_board.c -o $$@
$(BUILD)/$(1)/policy_test.elf: test/policy_test.c test/hexio.h mcu/startup.c mcu/mps2.ld $(BUILD)/$(1)/hgnc_policy.o
	$(ARM_CC) $(MCU_CPU_$(1)) $(MCU_CFLAGS) test/policy_test.c mcu/startup.c $(BUILD)/$(1)/hgnc_policy.o \
		$(MCU_LD) --specs=rdimon.specs -lm -o $$@
$(BUILD)/$(1)/board_test.elf: test/board_test.c mcu/startup.c mcu/mps2.ld $(BUILD)/$(1)/thruster_board.o
	$(ARM_CC) $(MCU_CPU_$(1)) $(MCU_CFLAGS) test/board_test.c mcu/startup.c $(BUILD)/$(1)/thruster_board.o \
		$(MCU_LD) --specs=rdimon.specs -o $$@
$(BUILD)/$(1)/bench.elf: mcu/bench.c mcu/semihost.h mcu/startup.c mcu/mps2.ld $(BUILD)/$(1)/hgnc_policy.o
	$(ARM_CC) $(MCU_CPU_$(1)) $(MCU_CFLAGS) -DHGNC_BARE mcu/bench.c mcu/startup.c $(BUILD)/$(1)/hgnc_policy.o \
		$(MCU_LD) --specs=nosys.specs -lm -o $$@
endef
$(foreach t,$(MCU_TARGETS),$(eval $(call mcu_target,$(t))))

MCU_PROGRAMS ?= policy_test board_test bench
mcu: $(foreach t,$(MCU_TARGETS),$(foreach p,$(MCU_PROGRAMS),$(BUILD)/$(t)/$(p).elf))

mcu-bench:
	cd .. && $(PYTHON) benchmarks/firmware_mcu.py

clean:
	rm -rf build
