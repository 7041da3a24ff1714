# Installs shapemend like a C library, and builds the C, C++ examples against the installed copy
# the way a host project would.
#
#   make -C examples-c install PREFIX=/usr/local   build the release library (cargo) and install
#                         the shared library with its SONAME links, the static archive, the header,
#                         shapemend.pc and the CMake package (lib/cmake/shapemend)
#   make -C examples-c    install into the staging prefix target/examples-c/stage, then build
#                         every example twice: against the shared library through pkg-config, and
#                         fully static
#   make -C examples-c check-pc   sanity checks of the generated shapemend.pc
#
# PROFILE=release (default) or debug picks the cargo build whose library is installed; the
# library is built when missing or older than the sources.
PROFILE ?= release
ROOT := $(abspath ..)
LIBDIR := $(ROOT)/target/$(PROFILE)
BUILD := $(ROOT)/target/examples-c
PREFIX ?= $(BUILD)/stage
VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' $(ROOT)/Cargo.toml | head -n 1)
# rustc --print native-static-libs for x86_64-unknown-linux-gnu; the crate links nothing else.
LIBS_PRIVATE := -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc
CMAKE_LIBS_PRIVATE := $(subst $() ,;,$(patsubst -l%,%,$(LIBS_PRIVATE)))
CARGO_PROFILE_FLAG := $(if $(filter release,$(PROFILE)),--release,)
# The release build keeps line tables for backtraces (178 MB shared library); the installed copy
# drops them (10 MB). STRIP= keeps them.
STRIP ?= strip --strip-debug
SOURCES := $(shell find $(ROOT)/src -name '*.rs') $(ROOT)/Cargo.toml $(ROOT)/build.rs

CC ?= cc
CXX ?= c++
CFLAGS ?= -std=c11 -Wall -Wextra -Werror -g -O1
CXXFLAGS ?= -std=c++17 -Wall -Wextra -Werror -g -O1

PKG_CONFIG := PKG_CONFIG_PATH=$(PREFIX)/lib/pkgconfig pkg-config
# Recursive (=) so pkg-config runs when a recipe needs it, after the .pc file exists.
SHAPEMEND_CFLAGS = $(shell $(PKG_CONFIG) --cflags shapemend)
SHAPEMEND_LIBS = $(shell $(PKG_CONFIG) --libs shapemend) -Wl,-rpath,$(PREFIX)/lib
# The same flags with the archive in place of -lshapemend, so the linker cannot pick the .so.
SHAPEMEND_STATIC_LIBS = $(patsubst -lshapemend,$(PREFIX)/lib/libshapemend.a,$(shell $(PKG_CONFIG) --static --libs shapemend))

C_EXAMPLES := mesh_tool restore errors soak faults
CXX_EXAMPLES := host
EXAMPLES := $(C_EXAMPLES) $(CXX_EXAMPLES)
CMAKE_DIR := $(PREFIX)/lib/cmake/shapemend
INSTALLED := $(PREFIX)/include/shapemend.h $(PREFIX)/lib/libshapemend.so.$(VERSION) \
	$(PREFIX)/lib/libshapemend.a $(PREFIX)/lib/pkgconfig/shapemend.pc \
	$(CMAKE_DIR)/shapemendConfig.cmake $(CMAKE_DIR)/shapemendConfigVersion.cmake

all: $(addprefix $(BUILD)/,$(EXAMPLES)) $(addsuffix _static,$(addprefix $(BUILD)/,$(EXAMPLES)))

install: $(INSTALLED)

# One cargo run makes both libraries (and regenerates the header).
$(LIBDIR)/libshapemend.so $(LIBDIR)/libshapemend.a &: $(SOURCES)
	cd $(ROOT) && cargo build $(CARGO_PROFILE_FLAG) --lib
	touch $(LIBDIR)/libshapemend.so $(LIBDIR)/libshapemend.a

$(PREFIX)/include/shapemend.h: $(ROOT)/include/shapemend.h
	install -D -m 644 $< $@

# Real file name with the full version, the SONAME link for the loader, the dev link for -l.
$(PREFIX)/lib/libshapemend.so.$(VERSION): $(LIBDIR)/libshapemend.so
	install -D -m 755 $< $@
	$(if $(STRIP),$(STRIP) $@)
	ln -sf libshapemend.so.$(VERSION) $(PREFIX)/lib/libshapemend.so.0
	ln -sf libshapemend.so.0 $(PREFIX)/lib/libshapemend.so

$(PREFIX)/lib/libshapemend.a: $(LIBDIR)/libshapemend.a
	install -D -m 644 $< $@
	$(if $(STRIP),$(STRIP) $@)

$(PREFIX)/lib/pkgconfig/shapemend.pc: shapemend.pc.in $(ROOT)/Cargo.toml Makefile
	mkdir -p $(dir $@)
	sed -e 's|@PREFIX@|$(PREFIX)|' -e 's|@VERSION@|$(VERSION)|' -e 's|@LIBS_PRIVATE@|$(LIBS_PRIVATE)|' $< > $@

# A clean clone has no target/examples-c; the examples' folder is made first (order-only).
$(BUILD):
	mkdir -p $@

$(addprefix $(BUILD)/,$(C_EXAMPLES)): $(BUILD)/%: %.c $(INSTALLED) | $(BUILD)
	$(CC) $(CFLAGS) $(SHAPEMEND_CFLAGS) $< -o $@ $(SHAPEMEND_LIBS) -lm -pthread

$(addsuffix _static,$(addprefix $(BUILD)/,$(C_EXAMPLES))): $(BUILD)/%_static: %.c $(INSTALLED) | $(BUILD)
	$(CC) $(CFLAGS) $(SHAPEMEND_CFLAGS) $< -o $@ $(SHAPEMEND_STATIC_LIBS) -pthread

$(addprefix $(BUILD)/,$(CXX_EXAMPLES)): $(BUILD)/%: %.cpp $(INSTALLED) | $(BUILD)
	$(CXX) $(CXXFLAGS) $(SHAPEMEND_CFLAGS) $< -o $@ $(SHAPEMEND_LIBS) -pthread

$(addsuffix _static,$(addprefix $(BUILD)/,$(CXX_EXAMPLES))): $(BUILD)/%_static: %.cpp $(INSTALLED) | $(BUILD)
	$(CXX) $(CXXFLAGS) $(SHAPEMEND_CFLAGS) $< -o $@ $(SHAPEMEND_STATIC_LIBS) -pthread

$(CMAKE_DIR)/%.cmake: %.cmake.in $(ROOT)/Cargo.toml Makefile
	mkdir -p $(dir $@)
	sed -e 's|@VERSION@|$(VERSION)|g' -e 's|@CMAKE_LIBS_PRIVATE@|$(CMAKE_LIBS_PRIVATE)|' $< > $@

# The .pc file parses, names this version, and its flags point into the prefix.
check-pc: $(PREFIX)/lib/pkgconfig/shapemend.pc
	$(PKG_CONFIG) --validate shapemend
	test "$$($(PKG_CONFIG) --modversion shapemend)" = "$(VERSION)"
	test "$$(echo $$($(PKG_CONFIG) --cflags shapemend))" = "-I$(PREFIX)/include"
	$(PKG_CONFIG) --static --libs shapemend | grep -q -- '-lpthread'
	test -f "$$($(PKG_CONFIG) --variable=libdir shapemend)/libshapemend.so.0"

clean:
	rm -rf $(BUILD)

.PHONY: all install check-pc clean
