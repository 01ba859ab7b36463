/*
 * Test harness: runs the unmodified arm firmware (an Arduino Uno ELF) in simavr.
 *
 * A test tool only (it links GPL-3 simavr): built by tests/firmware/simavr_arm.py, never shipped.
 *
 *   arm_harness FIRMWARE.elf [--mcp3208] [--eeprom FILE] [--fast]
 *
 * - The UART is bridged to a fresh pseudo-terminal (raw), which pyserial opens like a real board.
 * - The five potentiometer wipers are voltages in millivolts (AVcc = Vref = 5000 mV): on the
 *   on-chip ADC inputs A0-A4, or with --mcp3208 on CH0-CH4 of an emulated MCP3208 on the SPI bus
 *   (bit-level model of datasheet Figure 6-1, CS on D10, Vref 5000 mV).
 * - The HD44780 16x2 is simavr's hd44780 part, wired as firmware/planner3d_arm/config.h says
 *   (RS D8, E D9, D4-D7 on D4-D7, R/W low).
 * - The simulation is paced to wall-clock time (16 MHz) unless --fast.
 * - --eeprom FILE: the EEPROM is loaded from FILE if it exists and saved to it on "quit".
 *
 * Control, one line per command on stdin; replies on stdout (simavr's own chatter is discarded):
 *   mv CH MILLIVOLTS  ->  @ok
 *   spike CH MILLIVOLTS PERIOD  ->  @ok   every PERIOD-th on-chip conversion of CH reads
 *                                         MILLIVOLTS instead (PERIOD 0: off): filter tests
 *   lcd               ->  @lcd <row 0, 16 chars>|<row 1, 16 chars>
 *   time              ->  @time <simulated milliseconds>
 *   quit (or EOF)     ->  @bye
 * At start-up: "@pty /dev/pts/N".
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <pty.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_eeprom.h"
#include "avr_ioport.h"
#include "avr_spi.h"
#include "avr_uart.h"
#include "hd44780.h"
#include "sim_avr.h"
#include "sim_elf.h"

#define F_CPU 16000000UL
#define VREF_MV 5000
#define N_CHANNELS 5
#define EEPROM_SIZE 1024

static FILE *ctl;
static avr_t *avr;
static hd44780_t lcd;
static int pty_master = -1, pty_slave = -1;
static int uart_xoff = 0;
static unsigned char in_queue[256];
static size_t in_len = 0;

/* ---- UART <-> pty ------------------------------------------------------------------------- */
static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  unsigned char c = (unsigned char)value;
  (void)irq; (void)param;
  if (write(pty_master, &c, 1) < 0) { /* nobody reading and the pty is full: dropped, as on a wire */ }
}
static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; uart_xoff = 0; }
static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; uart_xoff = 1; }

static void feed_uart(void) {
  ssize_t n = read(pty_master, in_queue + in_len, sizeof(in_queue) - in_len);
  if (n > 0) in_len += (size_t)n;
  size_t sent = 0;
  avr_irq_t *input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  while (sent < in_len && !uart_xoff && sent < 8) avr_raise_irq(input, in_queue[sent++]);
  memmove(in_queue, in_queue + sent, in_len - sent);
  in_len -= sent;
}

/* ---- MCP3208 on SPI ----------------------------------------------------------------------- */
enum { MCP_WAIT_START, MCP_SGL, MCP_D2, MCP_D1, MCP_D0, MCP_SAMPLE, MCP_NULL, MCP_DATA, MCP_DONE };
static int use_mcp3208 = 0;
static uint32_t channel_mv[8];
static int mcp_state = MCP_WAIT_START, mcp_channel = 0, mcp_bit = 0;
static uint16_t mcp_code = 0;

static uint16_t mcp_convert(int channel) {
  uint32_t code = channel_mv[channel] * 4096u / VREF_MV; /* datasheet: code = 4096 Vin / Vref */
  return code > 4095 ? 4095 : (uint16_t)code;
}

/* One SPI clock: the bit the master sends in, the bit the converter drives out (1 = high-Z). */
static int mcp_clock(int in) {
  int out = 1;
  switch (mcp_state) {
    case MCP_WAIT_START: if (in) mcp_state = MCP_SGL; break;
    case MCP_SGL: mcp_state = MCP_D2; break; /* single-ended assumed (the firmware sends SGL=1) */
    case MCP_D2: mcp_channel = in << 2; mcp_state = MCP_D1; break;
    case MCP_D1: mcp_channel |= in << 1; mcp_state = MCP_D0; break;
    case MCP_D0: mcp_channel |= in; mcp_state = MCP_SAMPLE; break;
    case MCP_SAMPLE: mcp_code = mcp_convert(mcp_channel); mcp_state = MCP_NULL; break;
    case MCP_NULL: out = 0; mcp_state = MCP_DATA; mcp_bit = 11; break;
    case MCP_DATA: out = (mcp_code >> mcp_bit) & 1; if (--mcp_bit < 0) mcp_state = MCP_DONE; break;
    default: out = 0; break;
  }
  return out;
}

static void spi_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  uint8_t reply = 0;
  (void)irq; (void)param;
  for (int b = 7; b >= 0; --b) reply |= (uint8_t)(mcp_clock((value >> b) & 1) << b);
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_INPUT), reply);
}

static void cs_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  if (!value) mcp_state = MCP_WAIT_START; /* falling CS starts a conversion frame */
}

/* ---- potentiometers, LCD, EEPROM ---------------------------------------------------------- */
static uint32_t spike_mv[8], spike_period[8], conversions[8];

static void set_millivolts(int channel, uint32_t mv) {
  channel_mv[channel] = mv;
  if (!use_mcp3208) avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + channel), mv);
}

/* A conversion starts: the wiper voltage for it (the steady one, or a spike). */
static void adc_trigger_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  union { avr_adc_mux_t mux; uint32_t v; } e = {.v = value};
  (void)irq; (void)param;
  if (e.mux.kind != ADC_MUX_SINGLE || e.mux.src >= N_CHANNELS) return;
  int channel = e.mux.src;
  if (!spike_period[channel]) return;
  int spike = ++conversions[channel] % spike_period[channel] == 0;
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + channel),
                spike ? spike_mv[channel] : channel_mv[channel]);
}

static void print_lcd(void) {
  char row0[17], row1[17];
  memcpy(row0, lcd.vram + 0x00, 16);
  memcpy(row1, lcd.vram + 0x40, 16);
  row0[16] = row1[16] = 0;
  for (int i = 0; i < 16; ++i) {
    if ((unsigned char)row0[i] < 32 || (unsigned char)row0[i] > 126) row0[i] = '?';
    if ((unsigned char)row1[i] < 32 || (unsigned char)row1[i] > 126) row1[i] = '?';
  }
  fprintf(ctl, "@lcd %s|%s\n", row0, row1);
}

static void eeprom_io(const char *path, int save) {
  static uint8_t image[EEPROM_SIZE];
  avr_eeprom_desc_t desc = {.ee = image, .offset = 0, .size = EEPROM_SIZE};
  if (save) {
    avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &desc);
    FILE *f = fopen(path, "wb");
    if (f) { fwrite(desc.ee, 1, EEPROM_SIZE, f); fclose(f); }
  } else {
    FILE *f = fopen(path, "rb");
    if (!f) return;
    size_t n = fread(image, 1, EEPROM_SIZE, f);
    fclose(f);
    if (n == EEPROM_SIZE) avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &desc);
  }
}

/* ---- control ------------------------------------------------------------------------------ */
static char ctl_line[128];
static size_t ctl_len = 0;

/* Returns 0 when the harness should stop. */
static int handle_control(const char *line, const char *eeprom_path) {
  int channel;
  unsigned mv, period;
  if (sscanf(line, "mv %d %u", &channel, &mv) == 2 && channel >= 0 && channel < N_CHANNELS) {
    set_millivolts(channel, mv);
    fprintf(ctl, "@ok\n");
  } else if (sscanf(line, "spike %d %u %u", &channel, &mv, &period) == 3 && channel >= 0 && channel < N_CHANNELS) {
    spike_mv[channel] = mv;
    spike_period[channel] = period;
    conversions[channel] = 0;
    if (!period) set_millivolts(channel, channel_mv[channel]);
    fprintf(ctl, "@ok\n");
  } else if (strcmp(line, "lcd") == 0) {
    print_lcd();
  } else if (strcmp(line, "time") == 0) {
    fprintf(ctl, "@time %.3f\n", avr->cycle * 1000.0 / F_CPU);
  } else if (strcmp(line, "quit") == 0) {
    return 0;
  } else {
    fprintf(ctl, "@error unknown control command: %s\n", line);
  }
  (void)eeprom_path;
  return 1;
}

static int poll_control(const char *eeprom_path) {
  char buf[128];
  ssize_t n = read(STDIN_FILENO, buf, sizeof(buf));
  if (n == 0) return 0; /* EOF: the test went away */
  for (ssize_t i = 0; i < n; ++i) {
    if (buf[i] == '\n') {
      ctl_line[ctl_len] = 0;
      ctl_len = 0;
      if (!handle_control(ctl_line, eeprom_path)) return 0;
    } else if (ctl_len + 1 < sizeof(ctl_line)) {
      ctl_line[ctl_len++] = buf[i];
    }
  }
  return 1;
}

static double wall_seconds(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
  const char *elf = NULL, *eeprom_path = NULL;
  int realtime = 1;
  for (int i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--mcp3208") == 0) use_mcp3208 = 1;
    else if (strcmp(argv[i], "--fast") == 0) realtime = 0;
    else if (strcmp(argv[i], "--eeprom") == 0 && i + 1 < argc) eeprom_path = argv[++i];
    else elf = argv[i];
  }
  if (!elf) {
    fprintf(stderr, "usage: %s FIRMWARE.elf [--mcp3208] [--eeprom FILE] [--fast]\n", argv[0]);
    return 2;
  }
  /* Our replies keep the real stdout; simavr's printf chatter goes to /dev/null. */
  ctl = fdopen(dup(STDOUT_FILENO), "w");
  setvbuf(ctl, NULL, _IOLBF, 0);
  int devnull = open("/dev/null", O_WRONLY);
  dup2(devnull, STDOUT_FILENO);

  /* The ELF may come from a library built with or without symbol tables: leave room for both. */
  static union { elf_firmware_t fw; char room[sizeof(elf_firmware_t) + 65536]; } image;
  if (elf_read_firmware(elf, &image.fw) != 0) {
    fprintf(stderr, "arm_harness: cannot read %s\n", elf);
    return 2;
  }
  strcpy(image.fw.mmcu, "atmega328p");
  image.fw.frequency = F_CPU;
  image.fw.vcc = image.fw.avcc = image.fw.aref = VREF_MV;
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) return 2;
  avr_init(avr);
  avr_load_firmware(avr, &image.fw);
  avr->vcc = avr->avcc = avr->aref = VREF_MV;
  if (eeprom_path) eeprom_io(eeprom_path, 0);

  hd44780_init(avr, &lcd, 16, 2);
  avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), lcd.irq + IRQ_HD44780_RS);
  avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), lcd.irq + IRQ_HD44780_E);
  for (int i = 0; i < 4; ++i)
    avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 4 + i), lcd.irq + IRQ_HD44780_D4 + i);

  if (use_mcp3208) {
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_OUTPUT), spi_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 2), cs_hook, NULL);
  }
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), adc_trigger_hook, NULL);
  for (int c = 0; c < N_CHANNELS; ++c) set_millivolts(c, VREF_MV / 2);

  if (openpty(&pty_master, &pty_slave, NULL, NULL, NULL) != 0) {
    perror("arm_harness: openpty");
    return 2;
  }
  struct termios tio;
  tcgetattr(pty_slave, &tio);
  cfmakeraw(&tio);
  tcsetattr(pty_slave, TCSANOW, &tio);
  fcntl(pty_master, F_SETFL, O_NONBLOCK);
  fcntl(STDIN_FILENO, F_SETFL, O_NONBLOCK);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook, NULL);
  uint32_t uart_flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &uart_flags);
  uart_flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &uart_flags);
  fprintf(ctl, "@pty %s\n", ptsname(pty_master));

  const avr_cycle_count_t poll_cycles = F_CPU / 2000; /* every 0.5 ms of simulated time */
  avr_cycle_count_t next_poll = poll_cycles;
  double wall_start = wall_seconds();
  int running = 1;
  while (running) {
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(ctl, "@crashed state %d at %.3f ms\n", state, avr->cycle * 1000.0 / F_CPU);
      return 1;
    }
    if (avr->cycle < next_poll) continue;
    next_poll += poll_cycles;
    feed_uart();
    if (!poll_control(eeprom_path)) running = 0;
    if (realtime) {
      double ahead = avr->cycle / (double)F_CPU - (wall_seconds() - wall_start);
      if (ahead > 0.001) {
        struct timespec ts = {0, (long)(ahead * 1e9)};
        nanosleep(&ts, NULL);
      }
    }
  }
  if (eeprom_path) eeprom_io(eeprom_path, 1);
  fprintf(ctl, "@bye\n");
  return 0;
}
