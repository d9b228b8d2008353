"""The remote VLM judge: an OpenAI-compatible client with hard deadlines and the paper's prompt chain."""
