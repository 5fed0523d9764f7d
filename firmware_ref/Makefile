# firmware_ref: build and test the C reference on the host.
#   make                      policy + board test programs for BUNDLE (default: the shipped Floating Platform)
#   make BUNDLE=../models/intball2/bundle BUILD=build/intball2
#   make sanitize             the same with AddressSanitizer + UBSan (into $(BUILD)-san)
#   make bench                hgnc_act / hgnc_set_embedding timing at -O2 and RAM/flash from `size`
CC ?= cc
BUNDLE ?= ../models/floating_platform/bundle
BUILD ?= build/default
OPT ?= -O2
WARN := -std=c99 -Wall -Wextra -Werror -pedantic
CFLAGS_ALL = $(WARN) $(OPT) $(EXTRA_CFLAGS) -I. -I$(BUNDLE)
SAN := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1

.PHONY: all sanitize bench clean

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

clean:
	rm -rf build
