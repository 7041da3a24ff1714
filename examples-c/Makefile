# Builds the C examples against the header in ../include and the library cargo built.
# PROFILE=debug (default) or release.
PROFILE ?= debug
ROOT := $(abspath ..)
LIBDIR := $(ROOT)/target/$(PROFILE)
CFLAGS ?= -std=c11 -Wall -Wextra -Werror -g -O1
CPPFLAGS += -I$(ROOT)/include
BUILD := $(ROOT)/target/examples-c

all: $(BUILD)/mesh_tool $(BUILD)/mesh_tool_static

# The library's SONAME is libshapemend.so.0: give the loader that name beside the dev symlink.
$(BUILD)/lib/libshapemend.so.0: $(LIBDIR)/libshapemend.so
	mkdir -p $(BUILD)/lib
	ln -sf $(LIBDIR)/libshapemend.so $(BUILD)/lib/libshapemend.so.0
	ln -sf libshapemend.so.0 $(BUILD)/lib/libshapemend.so

$(BUILD)/mesh_tool: mesh_tool.c $(ROOT)/include/shapemend.h $(BUILD)/lib/libshapemend.so.0
	$(CC) $(CPPFLAGS) $(CFLAGS) $< -o $@ -L$(BUILD)/lib -lshapemend -Wl,-rpath,$(BUILD)/lib -lm

# Against the static library: Libs.private of the pkg-config file lists the same system libraries.
$(BUILD)/mesh_tool_static: mesh_tool.c $(ROOT)/include/shapemend.h $(BUILD)/lib/libshapemend.so.0
	$(CC) $(CPPFLAGS) $(CFLAGS) $< -o $@ $(LIBDIR)/libshapemend.a -lpthread -ldl -lm -lgcc_s -lc

clean:
	rm -rf $(BUILD)

.PHONY: all clean
