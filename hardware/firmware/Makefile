# Host build and test of the firmware core (no Arduino toolchain needed). rig_commands.h is
# generated from hardware/commands.py: `python -m hardware.commands --write` after editing it.
#   make -C hardware/firmware          # build and run build/test_core
#   make -C hardware/firmware clean
# Equivalent by hand:
#   python3 gen_vectors.py ../testvectors/protocol_vectors.json build/vectors.inc
#   g++ -std=c++17 -O1 -Wall -Wextra -Werror -Ibuild -I. rig_core.cpp test_core.cpp -o build/test_core
CXX ?= g++
PYTHON ?= python3
CXXFLAGS ?= -std=c++17 -O1 -g -Wall -Wextra -Wpedantic -Werror -fno-exceptions
BUILD := build
VECTORS := ../testvectors/protocol_vectors.json

.PHONY: all test clean
all: test

test: $(BUILD)/test_core
	./$(BUILD)/test_core

$(BUILD)/vectors.inc: $(VECTORS) gen_vectors.py
	@mkdir -p $(BUILD)
	$(PYTHON) gen_vectors.py $(VECTORS) $@

$(BUILD)/test_core: rig_core.cpp rig_core.h rig_commands.h test_core.cpp $(BUILD)/vectors.inc
	$(CXX) $(CXXFLAGS) -I$(BUILD) -I. rig_core.cpp test_core.cpp -o $@

clean:
	rm -rf $(BUILD)
