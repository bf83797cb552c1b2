// rlff-syncbox firmware: timestamps the camera's hot-shoe flash-sync pulse and answers pings.
//
// Board: any Arduino with a USB serial port and an external-interrupt pin (Uno, Nano, Leonardo,
// Micro). Protocol (115200 8N1, lines end in '\n'; box_us = 64-bit micros() since power-up):
//   host "V"          -> "V rlff-syncbox 1"
//   host "P <token>"  -> "P <token> <box_us>"      (clock-mapping ping)
//   host "T"          -> "OK T <box_us>"           (pulses TRIGGER_PIN for TRIGGER_MS)
//   pulse on SYNC_PIN -> "F <box_us>"              (stamped in the interrupt, at the edge)
//   anything else     -> "ERR unknown command"
//
// Wiring: hot-shoe centre contact -> optocoupler (e.g. PC817) LED via 1 kOhm, shoe ground ->
// LED cathode; the opto transistor pulls SYNC_PIN (internal pull-up) to GND while the flash
// contact is closed, so the exposure start is a FALLING edge. TRIGGER_PIN drives a second
// optocoupler whose transistor closes a remote-release or flash input; not needed for the
// Illum, which is triggered over ADB.

const uint8_t SYNC_PIN = 2;        // INT0 on Uno/Nano
const uint8_t TRIGGER_PIN = 4;
const uint8_t LED_PIN = 13;
const unsigned long TRIGGER_MS = 20;
const unsigned long DEBOUNCE_US = 2000;

volatile uint32_t overflowHigh = 0;   // extends micros() to 64 bits
volatile uint32_t lastLow = 0;
volatile uint64_t pulseQueue[8];
volatile uint8_t pulseHead = 0, pulseTail = 0;
volatile uint64_t lastPulseUs = 0;

// 64-bit microseconds; must be called more often than every 71 minutes (loop() does).
uint64_t micros64() {
  uint8_t sreg = SREG;
  noInterrupts();
  uint32_t low = micros();
  if (low < lastLow) overflowHigh++;
  lastLow = low;
  uint64_t t = ((uint64_t)overflowHigh << 32) | low;
  SREG = sreg;
  return t;
}

void onSyncPulse() {               // interrupts are already off inside an ISR
  uint32_t low = micros();
  if (low < lastLow) overflowHigh++;
  lastLow = low;
  uint64_t t = ((uint64_t)overflowHigh << 32) | low;
  if (t - lastPulseUs < DEBOUNCE_US) return;
  lastPulseUs = t;
  uint8_t next = (pulseHead + 1) & 7;
  if (next != pulseTail) { pulseQueue[pulseHead] = t; pulseHead = next; }
}

void printU64(uint64_t v) {
  char buf[21];
  int i = 20;
  buf[i] = '\0';
  do { buf[--i] = '0' + (v % 10); v /= 10; } while (v && i);
  Serial.print(&buf[i]);
}

char line[48];
uint8_t lineLen = 0;
unsigned long triggerOffAt = 0;

void handleLine() {
  line[lineLen] = '\0';
  if (strcmp(line, "V") == 0) {
    Serial.println("V rlff-syncbox 1");
  } else if (line[0] == 'P' && line[1] == ' ' && lineLen > 2) {
    uint64_t t = micros64();
    Serial.print("P "); Serial.print(&line[2]); Serial.print(' '); printU64(t); Serial.println();
  } else if (strcmp(line, "T") == 0) {
    uint64_t t = micros64();
    digitalWrite(TRIGGER_PIN, HIGH);
    digitalWrite(LED_PIN, HIGH);
    triggerOffAt = millis() + TRIGGER_MS;
    Serial.print("OK T "); printU64(t); Serial.println();
  } else if (lineLen > 0) {
    Serial.println("ERR unknown command");
  }
  lineLen = 0;
}

void setup() {
  pinMode(SYNC_PIN, INPUT_PULLUP);
  pinMode(TRIGGER_PIN, OUTPUT);
  pinMode(LED_PIN, OUTPUT);
  Serial.begin(115200);
  attachInterrupt(digitalPinToInterrupt(SYNC_PIN), onSyncPulse, FALLING);
}

void loop() {
  micros64();                                  // keep the 64-bit extension current
  while (pulseTail != pulseHead) {
    noInterrupts();
    uint64_t t = pulseQueue[pulseTail];
    pulseTail = (pulseTail + 1) & 7;
    interrupts();
    Serial.print("F "); printU64(t); Serial.println();
  }
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\n' || c == '\r') { handleLine(); }
    else if (lineLen < sizeof(line) - 1) { line[lineLen++] = c; }
  }
  if (triggerOffAt && (long)(millis() - triggerOffAt) >= 0) {
    digitalWrite(TRIGGER_PIN, LOW);
    digitalWrite(LED_PIN, LOW);
    triggerOffAt = 0;
  }
}
